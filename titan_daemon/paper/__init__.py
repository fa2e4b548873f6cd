"""``titan-daemon paper``: the paper's Section 2 (Table I, figures) and Fig. 13."""
