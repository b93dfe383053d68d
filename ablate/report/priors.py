"""The stated priors of the report's variance model, in one light module (the command line
shows them as defaults without importing the statistics)."""

DEFAULT_SEED_SD = 0.10  # seed-to-seed SD of a run's success when a design cannot measure it
