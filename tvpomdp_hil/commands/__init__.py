"""CLI verbs, one module each (see :mod:`tvpomdp_hil.cli`)."""
