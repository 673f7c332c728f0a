import json
import subprocess
import sys

from lumimvs.cli import main
from lumimvs.rig import Rig, get_preset


def test_rig_export_show_and_reload(tmp_path, capsys):
    out = tmp_path / "rig.json"
    assert main(["rig", "export", "lightstage-paper", "--scale", "0.125", "--out", str(out)]) == 0
    rig = Rig.load(out)
    assert (rig.camera.width, rig.camera.height) == (512, 375)
    assert rig.fingerprint() == get_preset("lightstage-paper", scale=0.125).fingerprint()
    capsys.readouterr()
    assert main(["rig", "show", str(out)]) == 0
    assert rig.fingerprint() in capsys.readouterr().out
    assert main(["rig", "show", "lightstage-lite", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["format"] == "lumimvs.rig"


def test_existing_output_is_not_overwritten(tmp_path, capsys):
    out = tmp_path / "rig.json"
    out.write_text("precious")
    assert main(["rig", "export", "lightstage-lite", "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    assert out.read_text() == "precious"
    assert main(["rig", "export", "lightstage-lite", "--out", str(out), "--overwrite"]) == 0
    assert Rig.load(out).n_leds == 1536


def test_bad_rig_json_is_one_clear_line(tmp_path, capsys):
    d = get_preset("lightstage-lite").to_dict()
    d["camera"]["K"] = [[1, 0], [0, 1]]
    bad = tmp_path / "rig.json"
    bad.write_text(json.dumps(d))
    assert main(["rig", "show", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and str(bad) in err and "camera.K" in err and "\n" not in err


def test_rig_plot_writes_png(tmp_path):
    out = tmp_path / "rig.png"
    assert main(["rig", "plot", "lightstage-lite", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_console_script_exit_code(tmp_path):
    # the installed entry point: a missing file is a non-zero exit with the message on stderr
    r = subprocess.run([sys.executable, "-m", "lumimvs.cli", "rig", "show", str(tmp_path / "nope.json")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "nope.json" in r.stderr
