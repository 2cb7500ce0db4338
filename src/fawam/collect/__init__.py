"""Collection into the episode store: scripted-expert demonstrations and intervention episodes.

    pool.py            the one resumable worker pool: existing-episode check, damaged-episode
                       repair, writability check, temp clean-up, progress bar, summary
    demos.py           one demonstration episode (the scripted expert at 30 Hz); collect, collect_preset
    interventions.py   one intervention episode (a chunk policy in fawam.runtime.ControlLoop with the
                       simulated operator as its command hook); collect_interventions
    command.py         `fawam collect ...`: its options (fields of CollectCommand) and the dispatch
"""
