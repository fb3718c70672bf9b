"""Offline analysis that never runs on the chair: the paper's metrics, assistance density,
questionnaires and the simulated study. It reads recorded sessions through chair_runtime and
is read by the web UI and the command line."""
