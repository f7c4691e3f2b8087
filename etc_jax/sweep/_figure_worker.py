"""Saves a share of a sweep's figures in a separate process (`plots.save_figures`).

    python -m etc_jax.sweep._figure_worker SHARE.pickle

SHARE.pickle holds (output folder, [(stem, pickled Figure), ...]).
"""

import pickle
import sys
from pathlib import Path

from .plots import save_figure


def main(path):
    out_dir, share = pickle.loads(Path(path).read_bytes())
    for stem, fig in share:
        save_figure(pickle.loads(fig), Path(out_dir), stem)


if __name__ == "__main__":
    main(sys.argv[1])
