"""`python -m ablate.cli`: the same app as the `ablate` console script."""

from ablate.cli import app

app()
