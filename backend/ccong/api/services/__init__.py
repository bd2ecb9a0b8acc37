"""What the routes do apart from HTTP, one module per resource: bodies turned into validated scenarios, jobs
created and enqueued after their rows commit, rows shaped into answer bodies. Queries are in ``ccong.db.repo``."""
