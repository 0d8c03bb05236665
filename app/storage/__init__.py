"""What a run leaves on disk: run directories (config, checkpoints, session state,
metrics.csv), the crash-safe replay journal, run.json's provenance, and the plots drawn from
metrics.csv. Imports `app.domains` and `app.events`."""
