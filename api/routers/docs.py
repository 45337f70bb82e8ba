"""GET /docs (Swagger UI) and GET /redoc (ReDoc) from files shipped in the package (api/static/, vendored
from the npm registry with their licences): the pages need no network, as robots often have none. FastAPI's
own pages load their scripts from a CDN; these are the same pages with local scripts."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, Request
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html, get_swagger_ui_oauth2_redirect_html
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

STATIC = Path(__file__).resolve().parents[1] / "static"
PREFIX = "/static/docs"  # where the assets are mounted
SWAGGER_UI_VERSION = "5.36.0"  # swagger-ui-dist (api/static/README.md)
REDOC_VERSION = "2.5.4"  # redoc

router = APIRouter(include_in_schema=False)


def static_files() -> StaticFiles:
    """The assets, to mount at PREFIX."""
    return StaticFiles(directory=STATIC)


def _root(request: Request) -> str:
    return request.scope.get("root_path", "").rstrip("/")


@router.get("/docs")
def swagger_ui(request: Request) -> HTMLResponse:
    root = _root(request)
    return get_swagger_ui_html(openapi_url=f"{root}/openapi.json", title=f"{request.app.title} - Swagger UI",
                               oauth2_redirect_url=f"{root}/docs/oauth2-redirect",
                               swagger_js_url=f"{root}{PREFIX}/swagger-ui/swagger-ui-bundle.js",
                               swagger_css_url=f"{root}{PREFIX}/swagger-ui/swagger-ui.css",
                               swagger_favicon_url=f"{root}{PREFIX}/swagger-ui/favicon-32x32.png")


@router.get("/docs/oauth2-redirect")
def swagger_ui_redirect() -> HTMLResponse:
    return get_swagger_ui_oauth2_redirect_html()


@router.get("/redoc")
def redoc(request: Request) -> HTMLResponse:
    root = _root(request)
    return get_redoc_html(openapi_url=f"{root}/openapi.json", title=f"{request.app.title} - ReDoc",
                          redoc_js_url=f"{root}{PREFIX}/redoc/redoc.standalone.js",
                          redoc_favicon_url=f"{root}{PREFIX}/swagger-ui/favicon-32x32.png", with_google_fonts=False)
