"""Performance measurements: the suite of ``umodel bench`` (:mod:`.suite`) and the cost of
the plants a user brings (:mod:`.plants`)."""
