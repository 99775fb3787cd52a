"""The service's routers, all under /api/v1."""
