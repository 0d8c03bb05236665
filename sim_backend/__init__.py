"""The PyBullet mock of the cell: another `robot` backend, plus the task scenes."""

import os
import sys


def _import_pybullet_quietly() -> None:
    # pybullet's C core prints "pybullet build time: ..." to fd 2 on import: noise on every
    # command and in every test log.
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "wb") as devnull:
            os.dup2(devnull.fileno(), 2)
            import pybullet  # noqa: F401
    finally:
        os.dup2(saved, 2)
        os.close(saved)


_import_pybullet_quietly()
