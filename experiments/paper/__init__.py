"""`python -m experiments.paper TABLE`: each table of RESULTS.md from one command.

`command` parses the command line and writes a table; `targets` and `more_targets` say
which runs each table needs and how it is tabulated (`scene_tables`, `grid_tables`,
`study_tables`; `e2_tables` tabulates E2's committed lever runs); `launch` makes the
missing runs with the experiment CLIs; `files` finds a run's files and records what made
them (docs/usage.md, "The paper's tables").
"""
