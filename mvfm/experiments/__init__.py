"""Comparisons of models: ``mvfm ablate`` runs a sweep under one MLflow experiment, ``mvfm report`` turns it into
the paper's Table I and figures."""
