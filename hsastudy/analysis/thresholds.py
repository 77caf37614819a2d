"""The two numbers every test of the analysis shares, in a module of their own so that the bulk
statistics of `power` (`bulkstats`) and the formatting need no statistics library (`stats`
imports pingouin, and pingouin matplotlib: 2.3 s of a power worker's start-up)."""

ALPHA = 0.05  # the significance level (paper)
MAX_ABS_VALUE = 1e150  # a sum of squares of larger values overflows a float
