"""Run by test_learning_distributed.py under torchrun: OUT [STOP_AT]: train on the toy places
into OUT (resuming what is there); with STOP_AT, rank 0 dies when it logs iteration STOP_AT."""

import sys

from test_learning_distributed import config, data  # this script's folder is on sys.path
from test_learning_train import logged

from learning.train import train_samples

stop = f"it {sys.argv[2]}/" if len(sys.argv) > 2 else None
with logged(stop, error=lambda msg: SystemExit(f"stopped at: {msg}")):
    train_samples(config(), *data(), sys.argv[1], resume=True)
