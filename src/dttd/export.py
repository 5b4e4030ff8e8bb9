"""``python -m dttd.export ckpt_path=<run>/checkpoints/best.ckpt format=onnx [output=PATH]``:
a trained network with its pose selection as ONNX (or ``format=export``: a torch.export
program). Everything is in :mod:`dttd.inference.export`."""

import sys

from dttd.inference.export import main

if __name__ == "__main__":
    sys.exit(main())
