"""A session around the trainers and the frozen policies: the state machine on the thread
that owns the cell (runner), evaluation and production as session stages, the Rerun
recording and its read-back, and the process's memory settings. Imports `app.training`,
`app.storage`, `app.domains`, `app.events`."""
