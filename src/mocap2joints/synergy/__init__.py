"""The synergy prior and what uses it: priors, glove measurement models, estimators."""
