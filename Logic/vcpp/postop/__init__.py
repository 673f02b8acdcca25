"""After a new CT: pre/post comparison (:mod:`.comparison`), the aspiration model for
simulated procedures (:mod:`.aspiration`), re-planning the residual (:mod:`.replan`) and the
demo's simulate -> compare -> re-plan workflow (:mod:`.workflow`)."""
