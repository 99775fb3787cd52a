"""The service: ``create_app(settings)`` builds the FastAPI app, ``run(host, port)`` serves it.

The lifespan starts the worker pool (processes by default: the walks are CPU-bound and the
event loop must stay free, see bench/bench_service.py), the job store and the thread pool
of the WebSocket streams, and loads the default robot once.
"""

from __future__ import annotations

import asyncio
import concurrent.futures as cf
import logging
import time
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import FileResponse, RedirectResponse
from fastapi_offline import FastAPIOffline
from fastapi.staticfiles import StaticFiles

from app import __version__, errors
from app.api import batches, engines, health, jobs, models, robots, stream, viewer, walks
from app.api.deps import AppState
from app.jobs import JobStore
from app.pool import WorkerPool
from app.robots import RobotCatalog
from app.settings import Settings
from app.worker import Paths

API_PREFIX = "/api/v1"
DOCS_ASSETS = (
    "/docs-assets"  # Swagger UI, ReDoc and the favicon, from the fastapi-offline package (no CDN: /docs works offline)
)
log = logging.getLogger("quadgait.app")


def page_dir() -> Path:
    """The web page's folder: the package data ``app/static`` of an installed wheel (the Docker image),
    else the source tree's top-level ``static/`` (a checkout, an editable install)."""
    here = Path(__file__).resolve().parent
    for folder in (here / "static", here.parent / "static"):
        if (folder / "index.html").is_file():
            return folder
    raise RuntimeError(f"the web page is missing: no index.html in {here / 'static'} or {here.parent / 'static'}")


STATIC_DIR = page_dir()


def plotly_js() -> Path:
    """plotly.js as the plotly wheel ships it (the page's plots; served by the service, never a CDN)."""
    import plotly

    return Path(plotly.__file__).resolve().parent / "package_data" / "plotly.min.js"


DESCRIPTION = """Dynamically stable walking patterns for humanoid robots (Suleiman et al., the quadratic
system model), as a service. `POST /api/v1/walks` computes a pattern; `/api/v1/jobs` does it in the
background; the WebSocket `/api/v1/walks/stream` streams it as the on-line engine computes it and
accepts footstep replans. See docs/api.md."""


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        catalog = RobotCatalog(settings.robot_files, settings.data_dir)
        job_store = JobStore(settings.job_ttl_seconds, settings.job_max_results, state_folder(settings) / "jobs.sqlite")
        pool = WorkerPool(
            settings.pool,
            settings.workers,
            settings.queue_bound,
            on_progress=job_store.progress,
            on_part=job_store.part,
            warm=("talos", Paths.of(settings)),
            memory_limit=settings.worker_memory_limit(),
            nice=settings.worker_nice,
            cancel_grace=settings.cancel_grace_seconds,
        )
        pool.start()
        streams = cf.ThreadPoolExecutor(settings.max_streams, thread_name_prefix="quadgait-stream")
        st = AppState(settings, catalog, pool, job_store, streams, settings.model_store())
        st.started = time.monotonic()
        app.state.quadgait = st
        # the default robot and the workers, ready before the first request
        await asyncio.gather(asyncio.to_thread(_preload, catalog), asyncio.to_thread(pool.warm_up))
        app.state.viewer = _start_viewer(settings, st) if settings.viewer_enabled else None
        try:
            yield
        finally:
            if app.state.viewer is not None:
                app.state.viewer.stop()
            jobs.interrupt_all(st)
            pool.shutdown()
            job_store.close()
            streams.shutdown(wait=False, cancel_futures=True)

    app = FastAPIOffline(
        title="quadgait",
        version=__version__,
        description=DESCRIPTION,
        lifespan=lifespan,
        docs_url="/docs",
        redoc_url="/redoc",
        openapi_url="/openapi.json",
        static_url=DOCS_ASSETS,
    )

    @app.get("/favicon.ico", include_in_schema=False)
    async def favicon():  # browsers ask for it on every page
        return RedirectResponse(f"{DOCS_ASSETS}/favicon.png", status_code=308)

    @app.get("/vendor/plotly.min.js", include_in_schema=False)
    async def plotly_script():  # the page's plotting library, from the installed plotly package
        return FileResponse(
            plotly_js(), media_type="text/javascript", headers={"Cache-Control": "public, max-age=86400"}
        )

    app.state.settings = settings
    for r in (
        walks.router,
        jobs.router,
        batches.router,
        models.router,
        robots.router,
        engines.router,
        health.router,
        stream.router,
        viewer.router,
    ):
        app.include_router(r, prefix=API_PREFIX)
    errors.install(app)
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["GET", "POST", "DELETE"],
            allow_headers=["*"],
        )
    app.add_middleware(errors.RequestContext, max_body_bytes=settings.max_body_bytes)
    app.mount("/", StaticFiles(directory=STATIC_DIR, html=True), name="static")  # the web page, after every API route
    return app


def state_folder(settings: Settings) -> Path:
    """The service's data folder (jobs.sqlite): the setting, else ``~/.local/state/quadgait``."""
    return Path(settings.state_dir) if settings.state_dir is not None else Path.home() / ".local" / "state" / "quadgait"


def _start_viewer(settings: Settings, st: AppState):
    from app.viewer import Viewer
    from app.viewer.walks import ViewerWalks

    return Viewer(
        settings.viewer_port,
        settings.host,
        walks=ViewerWalks(st),
        shadows=settings.viewer_shadows,
        environment_map=settings.viewer_environment_map,
    ).start()


def _preload(catalog: RobotCatalog) -> None:
    # the built-in robot is the default of every request: a service that cannot load it does not start
    catalog.get("talos")


def run(host: str | None = None, port: int | None = None, settings: Settings | None = None) -> None:
    """Serve the app with uvicorn (no reload), as ``quadgait serve`` does."""
    import uvicorn

    settings = settings or Settings()
    logging.basicConfig(level=settings.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    uvicorn.run(
        create_app(settings),
        host=host or settings.host,
        port=port if port is not None else settings.port,
        ws_max_size=settings.max_body_bytes,
        log_level=settings.log_level,
        lifespan="on",
    )
