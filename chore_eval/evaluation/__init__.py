"""The evaluation side's I/O: scoring a prediction folder against a BEHAVE-format GT
(:mod:`.scoring`), tables (:mod:`.tables`), markdown/CSV score folders and comparisons (:mod:`.report`)
and plots (:mod:`.plots`); the methods ``chore-eval run`` runs are :mod:`chore_eval.methods`."""
