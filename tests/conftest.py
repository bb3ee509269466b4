"""For every test: Hypothesis without deadlines (a deadline is a wall-clock assertion, and
on a shared machine it fails for reasons that have nothing to do with the code under test)."""

from hypothesis import settings

settings.register_profile("no-deadline", deadline=None)
settings.load_profile("no-deadline")
