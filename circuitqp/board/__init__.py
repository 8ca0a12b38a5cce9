"""A fixed, tolerance-drawn board of the MAV safety filter in the loop (see :mod:`circuitqp.board.model`)."""
