"""The plan document (``plan.json``: :mod:`.document`) and the execution journal
(:mod:`.journal`): the low layer every consumer of a plan reads through. numpy only."""
