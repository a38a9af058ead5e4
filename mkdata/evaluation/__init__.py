"""``mkdata eval``: the evaluations whose figures the README publishes (synthetic ground truth,
the paper's Table 1 protocol on real portraits, illumination invariance, false makeup)."""
