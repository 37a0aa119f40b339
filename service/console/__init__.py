"""The operator console: a web page where an operator sees the cell's tasks and fronts, compares
candidates and selects one (``scancell console``).

``accounts`` holds the local operator accounts (scrypt-hashed passwords, each tied to the
operator's signing key); ``board`` follows the cell on Zenoh and keeps what the page shows;
``app`` is the ASGI application (Starlette, served by uvicorn) with its WebSocket; ``static/``
is the page itself, served locally with plotly's bundled script (no CDN: cells are often offline).
"""
