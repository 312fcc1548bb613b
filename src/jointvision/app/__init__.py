"""The application layer: one module per use (track, live, calibrate, plan, prints, reports, lab, demo, batch,
bench). Each function checks its outputs before it processes anything (``files.Outputs``), runs its steps and
writes its files atomically; progress is reported through plain callbacks and nothing here prints. The CLI
parses options, calls one of these and prints."""
