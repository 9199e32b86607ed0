"""Who may use a viewer: the holder of its random token, as with Jupyter.
Every HTTP request (the page, its scripts, the state and screenshot routes)
and the WebSocket must carry the token (``?token=`` or trame's ``?secret=``)
or the cookie trame sets for it; anything else gets 403."""

from __future__ import annotations

import secrets

from aiohttp import web
from trame_server import auth


def new_token() -> str:
    return secrets.token_urlsafe(24)


def middleware(token: str, get_port):
    @web.middleware
    async def fieldray_token(request: web.Request, handler):
        given = request.query.get("token") or request.query.get(auth.SECRET_PARAM)
        if given is not None and auth.check_secret(token, given):
            if request.path == "/" and auth.SECRET_PARAM not in request.query:
                # trame's client reads the WebSocket secret from ?secret=.
                q = dict(request.query)
                q[auth.SECRET_PARAM] = given
                raise web.HTTPFound(request.rel_url.with_query(q))
            return await handler(request)
        if auth.check_cookie(token, request.headers, get_port()):
            return await handler(request)
        return web.Response(status=403, text="fieldray view: this page needs the URL with its "
                            "token (printed when the viewer started)\n")

    return fieldray_token
