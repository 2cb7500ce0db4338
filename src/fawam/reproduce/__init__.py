"""`fawam reproduce`: the paper's experiments in simulation, orchestrated from the existing
commands, and the report beside the paper's numbers.

    command.py   ReproduceCommand (the CLI's options) and the step runner
    plan.py      the steps: collection, training of every variant, interventions, correctors,
                 evaluations (Tables 1-3, tau, 120 Hz corrector, latency), the drawn trace
    steps.py     running one step with the command that owns it; whether its artifact is complete
    ledger.py    stages.json (outcome and wall time per step) and the progress lines with ETA
    paper.py     the paper's numbers, cited
    results.py   eval_info.json -> rows (rates, Wilson intervals, times, failures, provenance)
    claims.py    the paper's claims checked by a written rule
    figures.py   the PNGs
    report.py    report.md, and results.json (the same rows and verdicts as data)
"""
