"""fleetsafe.api: the REST API (FastAPI), thin routers over service/."""
