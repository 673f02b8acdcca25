"""What a plan result is written as: ``plan.json``, markups curve, coverage segments, CSV,
VTK polydata (:mod:`.files`) and pictures (:mod:`.render`)."""
