"""Webhooks, below the API: where a callback URL may point (``egress``: the address policy, checked at
submission and pinned at each delivery) and the dispatcher that POSTs ended analyses, sweeps and studies
(``delivery``: a background thread of the API process, like ``ccong.jobs.reaper``). Their queries are in
``ccong.db.webhooks``."""
