"""The paper's simulation study (Section VI): scenario files, setup, runner, metrics, figures,
report."""
