"""The REST service (FastAPI): ``create_app(settings)`` in ``ccong.api.app``."""
