"""cli"""

#: Exit status of a command that ran but produced nothing: no view predicted, no frame scored, or the
#: ablation's main row (g) without scores. Bad input is 2.
EXIT_NOTHING_DONE = 1
