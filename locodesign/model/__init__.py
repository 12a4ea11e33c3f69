"""The physics: the train (:mod:`.plant`), boxes of uncertain parameters (:mod:`.uncertainty`)
and pole regions (:mod:`.region`).  Imports nothing else of locodesign but the errors."""
