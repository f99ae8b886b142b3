"""Host-side layout shared by every law's device tables."""
import numpy as np

from .._ti import np_real


def with_base_and_wall(pair, base, wall):
    """[S, S] pair values plus the base (column S) and flat-wall (column S + 1) values of each
    species, as the laws' [S, S + 2] fields hold them."""
    return np.concatenate([pair, np.asarray(base)[:, None], np.asarray(wall)[:, None]],
                          1).astype(np_real())
