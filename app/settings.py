"""The service's settings, from the environment (prefix ``QUADGAIT_``) or given to ``create_app``.

List settings take JSON in the environment: ``QUADGAIT_ROBOT_FILES='["/srv/robots/hrp4c.toml"]'``.

This is the one place the environment is read: the engine gets its folders from here, as
objects (:meth:`Settings.model_store`, :meth:`Settings.mesh_cache`), never from ``os.environ``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Literal

from pydantic import Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict

from engine.models.store import ModelStore


def _default_workers() -> int:
    return max(1, min(4, os.cpu_count() or 1))


def _user_cache() -> Path:
    """``$XDG_CACHE_HOME/quadgait``, or ``~/.cache/quadgait`` (the XDG base directory rule)."""
    base = os.environ.get("XDG_CACHE_HOME")
    return (Path(base) if base else Path.home() / ".cache") / "quadgait"


class Settings(BaseSettings):
    """Every knob of the service (see docs/api.md, "Settings")."""

    model_config = SettingsConfigDict(env_prefix="QUADGAIT_", extra="ignore")

    host: str = Field("127.0.0.1", description="address to listen on")
    port: int = Field(8000, ge=0, le=65535, description="HTTP/WebSocket port")
    viewer_port: int = Field(8080, ge=0, le=65535, description="port of the 3-D viewer (viser)")
    viewer_host: str | None = Field(
        None,
        description="the host name the page embeds the 3-D viewer from; best another site than the page's own, so "
        "that the browser runs the view in a process of its own (null: the page's host, localhost and 127.0.0.1 swapped)",
        max_length=253,
        pattern=r"^[A-Za-z0-9.\-\[\]:]+$",
    )
    viewer_enabled: bool = Field(
        True, description="start the 3-D viewer (viser) on viewer_port with the service (false: the API and page only)"
    )
    viewer_shadows: bool = Field(
        False,
        description="the 3-D view's lights cast shadows: each frame renders the robot twice (a browser without a GPU "
        "renders in software, where that doubles the view's CPU on the machine the browser runs on)",
    )
    viewer_environment_map: bool = Field(
        False,
        description="light the 3-D view with viser's environment map (image-based lighting) besides its default "
        "lights: in a browser without a GPU its frames kept the view busy for seconds after each walk shown",
    )
    robot_files: list[Path] = Field(
        default_factory=list, description="extra robot files (TOML) the service may load; their stem is the robot name"
    )
    data_dir: Path | None = Field(
        None, description="folder of robot files known by name (default: the project's robots/)"
    )
    model_dir: Path | None = Field(
        None,
        description="the model store's folder: identified model versions and which one is active (default: the cache folder's models/)",
    )
    cache_dir: Path = Field(
        default_factory=_user_cache,
        description="the user's cache folder: models/ (unless model_dir says otherwise) and meshes/, the meshes converted for MuJoCo (default: $XDG_CACHE_HOME/quadgait or ~/.cache/quadgait)",
    )
    state_dir: Path | None = Field(
        None,
        description="the service's data folder: jobs.sqlite, the jobs' states and results (default: ~/.local/state/quadgait)",
    )
    admin_token: SecretStr | None = Field(
        None,
        description="token of identification jobs and model promotion/rollback over HTTP (header Authorization: Bearer ...); unset: those are off",
    )
    identify_on_first_use: bool = Field(
        True,
        description="a walk job (or stream) of a robot with no model at all identifies it first, without the admin token; its model becomes active as the robot's first",
    )

    max_steps: int = Field(
        200, ge=1, le=10_000, description="steps of one walk (footsteps after the two starting ones)"
    )
    max_samples: int = Field(40_000, ge=100, description="samples of one pattern")
    max_preview_seconds: float = Field(
        3.0, gt=0, description="bound on the engine options that declare a preview-horizon cost [s]"
    )
    max_basis_size: int = Field(
        2000, ge=1, description="bound on the engine options that declare a basis-size cost (B-splines per axis)"
    )
    max_body_bytes: int = Field(1_000_000, ge=1_000, description="request body / WebSocket message size")
    max_chunk: int = Field(5_000, ge=1, description="largest WebSocket chunk [samples]")

    workers: int = Field(
        default_factory=_default_workers, ge=1, le=64, description="worker processes (or threads) for /walks and /jobs"
    )
    pool: Literal["process", "thread"] = Field("process", description="kind of worker pool")
    queue_bound: int = Field(
        32, ge=1, description="walks and jobs queued or running at once; beyond: 503 with Retry-After"
    )
    max_streams: int = Field(8, ge=1, description="WebSocket streams computing at once")
    worker_memory_mb: int | None = Field(
        None,
        ge=0,
        description="address-space limit of each worker process [MiB] (None: 80 % of the machine's memory shared by the workers, at least 1 GiB; 0: none)",
    )
    worker_nice: int = Field(
        0,
        ge=0,
        le=19,
        description="niceness added to each worker process (0: the service's priority). Above 0 the CPU-bound walks yield "
        "a core to the event loop and to every other process of the machine at the service's priority, such as the "
        "browser showing the workspace on the same machine: on 2 cores, 10 made the page's whole-body walk wait for a "
        "core longer than it computed (docs/results.md, web)",
    )
    cancel_grace_seconds: float = Field(
        0.1,
        ge=0,
        le=10,
        description="how long a cancelled running task may take to stop by itself before its worker is terminated and replaced [s]",
    )
    stream_first_message_seconds: float = Field(
        10.0, gt=0, description="a WebSocket that sends no first message within this time is closed [s]"
    )
    stream_min_pace: float = Field(0.5, gt=0, description="lowest numeric WebSocket 'pace' (times real time)")
    stream_max_seconds: float = Field(
        600.0, gt=0, description="longest WebSocket stream, from its first message to its end [s]"
    )
    stream_send_timeout_seconds: float = Field(
        10.0,
        gt=0,
        description="how long a stream waits for a client that does not read before it ends it with an error [s]",
    )
    ws_allowed_origins: list[str] = Field(
        default_factory=list,
        description="origins (scheme://host[:port]) whose pages may open WebSockets, besides the service's own; '*': any",
    )
    job_ttl_seconds: float = Field(600.0, gt=0, description="how long a finished job's result is kept [s]")
    job_max_results: int = Field(100, ge=1, description="how many finished jobs are kept")
    identify_plans: int = Field(
        40,
        ge=4,
        le=400,
        description="walks drawn by the identification a first walk job of a robot without a model runs",
    )
    ray_address: str | None = Field(
        None,
        description="POST /batches and the identifications' data walks on Ray: 'auto' (the cluster of this machine's `ray start`), ray://host:10001, 'local'; None: the worker's own processes",
    )

    cors_origins: list[str] = Field(default_factory=list, description="origins allowed by CORS (empty: CORS off)")
    log_level: str = Field("info", description="uvicorn / app log level")

    def model_folder(self) -> Path:
        """The model store's folder: ``model_dir``, else ``cache_dir/models``."""
        return Path(self.model_dir) if self.model_dir is not None else Path(self.cache_dir) / "models"

    def model_store(self) -> ModelStore:
        """The model store of :meth:`model_folder` (and the shipped models), the one the engine is given."""
        return ModelStore(self.model_folder())

    def mesh_cache(self) -> Path:
        """The folder of the meshes converted for MuJoCo (engine.simulation.meshes)."""
        return Path(self.cache_dir) / "meshes"

    def worker_memory_limit(self) -> int | None:
        """[bytes] each worker's limit (see worker_memory_mb), None for none."""
        from app.pool import default_memory_limit

        if self.worker_memory_mb == 0:
            return None
        return (
            self.worker_memory_mb * 2**20 if self.worker_memory_mb is not None else default_memory_limit(self.workers)
        )
