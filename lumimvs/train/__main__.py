"""``python -m lumimvs.train [options of lumimvs train]`` is ``lumimvs train --ddp``: the entry point
of data-parallel training, ``torchrun --nproc-per-node N -m lumimvs.train --rig ... --out ...``."""

import sys

from lumimvs.cli import main

if __name__ == "__main__":
    sys.exit(main(["train", "--ddp", *sys.argv[1:]]))
