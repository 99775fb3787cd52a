"""quadgait's service: the HTTP/WebSocket API (app.main.create_app) and the command line (app.cli)."""

__version__ = "0.1.0"
