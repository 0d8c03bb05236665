"""What the cell is asked to do, as data and rules: the tasks (Tables II-IV), the methods
(Table V), the autonomous resets, success from the cell's own signals, the backend registry,
and the robot time a primitive costs. Imports `robot`, `sim_backend` (through the registry),
`learning`'s configs; nothing else of `app`."""
