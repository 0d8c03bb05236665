"""Where a policy may act: every action-mask rule with its own config (`MaskConfig`), the
task's choice (app/domains/tasks.py builds one per policy and action space), applied by
`ActionMasks`, which the agent is given. The rules: grasps above the table (Table III),
pushes that start near an object with the closed fingers clear of it and of the walls, and
end on a line through one (push_lines.py), and the open jaws' room at a grasp
(jaw_clearance.py). Arrays in, arrays out, like the rest of `learning`."""
