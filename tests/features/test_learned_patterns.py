from lumimvs.features.methods.learned import same_patterns_as

BASE = "a" * 64


def card(freeze, init_sha):
    return {"weights_sha256": "b" * 64, "train_config": {"freeze_patterns": freeze},
            "init_model": None if init_sha is None else {"weights_sha256": init_sha}}


def test_only_a_frozen_fine_tune_of_the_photographed_model_reads_its_photos():
    assert same_patterns_as(card(True, BASE), BASE)
    assert not same_patterns_as(card(False, BASE), BASE)        # its patterns moved
    assert not same_patterns_as(card(True, "c" * 64), BASE)     # frozen, but from another model
    assert not same_patterns_as(card(True, None), BASE)         # no init model at all
    assert not same_patterns_as({"weights_sha256": "b" * 64}, BASE)  # a card without training records
