"""Where the stopping rules (app/training/evidence.py) would end each stage of finished runs,
replayed from their metrics.csv: one JSON object, per run the step each stage became learnt, stalled
and would have ended, with the evidence then, and the picks stage 1 took.

    python scripts/stage_evidence.py RUN_DIR [RUN_DIR ...]

Used to choose the rules' window, patience and AUC from the learning curves at hand
(docs/experiments.md, "Training that ends on evidence"); it costs no robot time.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

from app.storage.runs import RunDir
from app.training.evidence import main_tracker, support_tracker


def replay(run_dir: Path) -> dict:
    run = RunDir.open(run_dir)
    config = run.config()
    out: dict = {"run": str(run_dir), "task": config.task, "seed": config.seed}
    main, support = main_tracker(), support_tracker()
    first: dict[str, dict] = {}
    supported = False  # a supporting primitive ran since the last main pick
    main_steps = 0
    with run.metrics_path.open(newline="") as f:
        for row in csv.DictReader(f):
            step, stage = int(row["step"]), row["stage"]
            main_steps += stage == "main"
            ok = row["success"] in ("1", "True")
            if stage == "main" and row["explored"] not in ("1", "True"):
                main.add(ok, float(row["value"]))
                verdict, key = main.main_verdict(), "main"
            elif stage == "support" and row["policy"] == "support":
                supported = True
                continue
            elif stage == "support" and supported:
                supported = False
                support.add(ok)
                exploring = config.support_epsilon(step) > config.support_epsilon_end + 1e-9
                verdict, key = support.support_verdict(exploring), "support"
            else:
                continue
            for what, flag in (("learnt", verdict.learnt), ("stalled", verdict.stalled)):
                if flag:
                    first.setdefault(f"{key}_{what}", {"step": step})
            if verdict.learnt and verdict.stalled and f"{key}_ends" not in first:
                first[f"{key}_ends"] = {"step": step, "reason": verdict.reason}
    return out | first | {"main_steps": main_steps}


if __name__ == "__main__":
    print(json.dumps({"runs": [replay(Path(p)) for p in sys.argv[1:]]}, indent=1))
