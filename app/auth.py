"""The admin token: what guards identification and model promotion over HTTP.

``settings.admin_token`` (``QUADGAIT_ADMIN_TOKEN``) unset: those routes are off (403 saying
so). Set: the request carries ``Authorization: Bearer <token>``; none is a 401, another token
a 403. Compared in constant time.
"""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, HTTPException, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

bearer = HTTPBearer(auto_error=False, description="the service's admin token (QUADGAIT_ADMIN_TOKEN)")
Credentials = Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]
# the operation extra of a route that takes the token but does not always need it (POST /jobs:
# identification jobs only): the empty requirement {} says "no token" is an alternative
TOKEN_OPTIONAL = {"security": [{}]}


def check_admin(settings, credentials: HTTPAuthorizationCredentials | None, what: str) -> None:
    """Raise the 401/403 of a request without the admin token (``what``: the action, for the message)."""
    token = settings.admin_token.get_secret_value() if settings.admin_token is not None else ""
    if not token:
        raise HTTPException(403, f"{what} over HTTP is off: this service has no admin token (set QUADGAIT_ADMIN_TOKEN)")
    if credentials is None:
        raise HTTPException(
            401,
            f"{what} needs the service's admin token (header 'Authorization: Bearer <token>')",
            headers={"WWW-Authenticate": "Bearer"},
        )
    if not hmac.compare_digest(credentials.credentials.encode(), token.encode()):
        raise HTTPException(403, f"{what}: wrong admin token")


def admin(what: str):
    """A route dependency that requires the admin token for ``what``."""

    async def dependency(request: Request, credentials: Credentials) -> None:
        check_admin(request.app.state.settings, credentials, what)

    return Depends(dependency)
