"""The session's allocator setting: freed large blocks leave RSS (app.session.memory)."""

import platform
import subprocess
import sys

import pytest

# A 16 MB block freed raises glibc's mmap threshold; 100 blocks of 1 MB then come from the
# heap, and freeing all but the newest leaves them resident behind it (glibc's mallopt(3)).
SCRIPT = """
import sys, numpy as np
from app.session.memory import give_back_large_blocks
def rss_mb():
    return int(open('/proc/self/statm').read().split()[1]) * 4096 / 1e6
if sys.argv[1] == 'fixed':
    assert give_back_large_blocks()
big = np.ones(2_000_000); del big
blocks = [np.ones(125_000) for _ in range(100)]
held = rss_mb()
newest = blocks[-1]; del blocks
print(held - rss_mb())
"""


def freed_mb(mode: str) -> float:
    run = subprocess.run(
        [sys.executable, "-c", SCRIPT, mode], capture_output=True, text=True, check=True
    )
    return float(run.stdout)


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc's allocator only")
def test_freed_large_blocks_leave_the_process_with_the_threshold_fixed():
    assert freed_mb("fixed") > 80  # 99 of the 100 MB given back
    assert freed_mb("default") < 20  # glibc's own: they stay resident


def test_a_stage_plot_leaves_no_figure_behind(tmp_path):
    """A matplotlib figure is a web of reference cycles: the plot writer collects it once
    the plot is written, rather than leaving it to a full collection that a long session
    makes rare (its figures, about 3 MB each, were most of a session's memory growth)."""
    import gc

    from matplotlib.figure import Figure

    from app.storage.plots import PlotWriter

    (tmp_path / "metrics.csv").write_text(
        "stage,step,episode,policy,rolling_success,epsilon,main_value,sigma\n"
        + "".join(f"main,{k},{k},main,0.5,0.3,0.4,0.5\n" for k in range(1, 30))
    )
    writer = PlotWriter()
    gc.disable()  # only what the writer collects itself is collected
    try:
        for _ in range(3):
            writer.request(tmp_path, "main").result()
        alive = sum(type(o) is Figure for o in gc.get_objects())
    finally:
        gc.enable()
    assert (tmp_path / "plots" / "main.png").is_file()
    assert alive == 0
