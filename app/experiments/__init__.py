"""Experiments over many runs: sweeps (Ray), the reliability run, learning curves, and the
Fig. 5 report. May import every other room of `app`; nothing in `app` imports it but the
commands."""
