"""What a run leaves behind: its log (run_log), metrics.json (metrics, DESIGN.md §6),
the figures and the units the tables show the metrics in (display_units).

Import the modules themselves: this file imports nothing, so the light ones (run_log,
display_units) do not load matplotlib with the figures."""
