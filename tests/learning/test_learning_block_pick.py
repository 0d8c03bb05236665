"""Learning itself, end to end on the sim (marked slow: about two minutes; CI runs it).

A short seeded main-policy run on Block-Pick: its greedy success on reachable blocks must rise
well above the untrained network's. A broken update, target, mask or replay fails this.
"""

import pytest

from app.domains.backends import make_cell
from app.domains.tasks import agent_config, get_task
from app.storage.runs import RunConfig
from app.training.declutter import evaluate_main
from app.training.supervisor import MainPolicyTrainer
from learning.agent import ASRAgent

STEPS, EPISODES = 250, 30


@pytest.mark.slow
def test_the_main_policy_learns_to_pick_blocks_in_250_picks(workspace):
    task = get_task("block-pick")
    config = RunConfig(
        task=task.name, seed=0, steps=STEPS, stages=("main",), agent=agent_config(task.main)
    )
    cell = make_cell("sim", workspace, task, 0)
    eval_cell = make_cell("sim", workspace, task, 10_000, {"placement": "reachable"})
    trainer = MainPolicyTrainer(config, task, cell, ASRAgent(config.agent, seed=0))
    try:
        before = evaluate_main(trainer.agent, eval_cell, task, EPISODES).rate
        trainer.train()
        after = evaluate_main(trainer.agent, eval_cell, task, EPISODES).rate
    finally:
        trainer.close()
        cell.close()
        eval_cell.close()
    assert after >= 0.8 and after >= before + 0.4, (before, after)
