"""GET /ui: the service's page (docs/ui.md). Plain HTML, CSS and JavaScript shipped in the package
(api/ui/, package data): nothing is fetched from elsewhere and nothing is built at install time.

The page's files hold no data and are served without the token (like /docs); everything the page shows
comes from /v1 and /v1/stream, with the token the page asks for when the server sets PCW_TOKEN. A strict
Content-Security-Policy keeps the page to its own files and its own origin's connections."""

from __future__ import annotations

from pathlib import Path as FilePath

from fastapi import APIRouter, HTTPException, Path
from fastapi.responses import FileResponse

router = APIRouter(tags=["ui"])

UI_DIR = FilePath(__file__).resolve().parent.parent / "ui"
MEDIA_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
               ".css": "text/css; charset=utf-8", ".svg": "image/svg+xml"}
HEADERS = {
    "Content-Security-Policy": "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
                               "connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-cache",
}


def _file(name: str) -> FileResponse:
    path = UI_DIR / name
    if path.suffix not in MEDIA_TYPES or path.parent != UI_DIR or not path.is_file():
        raise HTTPException(404, f"no such file of the page: {name!r}")
    return FileResponse(path, media_type=MEDIA_TYPES[path.suffix], headers=HEADERS)


@router.get("/ui", include_in_schema=False)
async def page() -> FileResponse:
    return _file("index.html")


@router.get("/ui/{name}", include_in_schema=False)
async def asset(name: str = Path(pattern=r"^[a-z][a-z0-9_-]*\.(js|css|svg)$")) -> FileResponse:
    return _file(name)
