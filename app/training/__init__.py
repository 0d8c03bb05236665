"""Learning on the cell: the episode engine, primitives from a policy's decision, the two
stages' trainers (supervisor), their evidence and gate, the hand-over between the stages,
sigma's calibration, VPG-Equi's parallel training, and greedy evaluation (declutter).
Imports `app.domains`, `app.storage`, `app.events`, and `learning` / `robot`."""
