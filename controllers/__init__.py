"""Step-level policies that choose beta_v: the event-based reference controller and baselines."""
