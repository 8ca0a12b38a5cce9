"""The physical board: the fixed, tolerance-drawn board model of the MAV safety filter in the loop
(:mod:`circuitqp.board.model`), the part-variation model (:mod:`~circuitqp.board.variations`), E-series values
(:mod:`~circuitqp.board.eseries`), footprints, the bill of materials (:mod:`~circuitqp.board.bom`) and the KiCad
export (:mod:`~circuitqp.board.kicad`)."""
