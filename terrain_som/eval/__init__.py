"""The paper's evaluation protocol: data sets, models, typed results, report, figures."""
