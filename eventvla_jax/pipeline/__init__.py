"""The job layer: moving a run folder between machines (:mod:`.transfer`)."""
