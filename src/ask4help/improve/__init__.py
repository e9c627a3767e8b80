"""Learning from the help: ``ask4help improve`` fine-tunes the agent on the expert's interventions,
re-fits and re-calibrates the asker, round after round (:mod:`ask4help.improve.run`)."""
