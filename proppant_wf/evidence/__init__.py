"""The evidence loop (docs/evidence.md): studies of measured series (:mod:`.measurements`), the model against
them (:mod:`.compare`, :mod:`.report`), the missing effect (:mod:`.diagnose`), adding it with the error ledger
(:mod:`.calibrate`) and studies with a hidden effect (:mod:`.synth`). Runs on the fast model.
"""
