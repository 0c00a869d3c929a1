"""The paper's protocol end to end: learn training variations, fit PerF and the baselines,
query unseen variations, simulate every answer, tabulate and plot."""
