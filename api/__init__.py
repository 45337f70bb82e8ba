"""The HTTP service (FastAPI). The application object is api.app:app."""
