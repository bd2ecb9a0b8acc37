"""Request and response bodies of /api/v1, one module per resource (``common``: what they share). Request bodies
forbid unknown fields, so a misspelt field answers 422 naming it. A schema module imports no service or route."""
