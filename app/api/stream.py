"""WebSocket /walks/stream: a walk streamed in chunks as the engine computes it, replannable.

Protocol (docs/api.md, "WebSocket"): the client sends the /walks body (plus "pace" and
"chunk"); the server sends "started", then "samples" chunks (and "progress" for engines
without a stepper), then "done" or "error". While the stream runs, the client may send
{"type": "replan", "footsteps" | "walk"}; the server answers "replanned" (with from_k) or an
"error" that does not stop the stream.
"""

from __future__ import annotations

import asyncio
import logging
import time
from dataclasses import replace
from urllib.parse import urlsplit

import orjson
from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from pydantic import ValidationError

from app import worker
from app.api.deps import outcome, state
from app.errors import BodyError, error_body, loads_body, validation_detail
from app.pool import Busy
from app.schemas import ReplanMessage, StreamRequest
from app.api.jobs import start_identification
from app.models import active_model
from app.plans import check_sample_limit
from engine.engines.divergence import describe_model
from app.service import check_steps, is_online, prepare
from engine.errors import EngineError
from engine.generate import make_stepper
from engine.planning.footsteps import FootstepPlan
from engine.streaming import OnlineSession, continue_walk, session_pattern

router = APIRouter(tags=["stream"])
log = logging.getLogger("quadgait.stream")
_CLOSED = object()


def _validation_detail(exc: ValidationError, root: str) -> list:
    return validation_detail(exc.errors(include_url=False), root)


IDENTIFY_POLL = 0.25  # [s] between progress messages of an identification the stream waits for


# a client that stopped reading gets its error once it reads again, if within this many send
# timeouts (the server's keep-alive pings, 20 s + 20 s, would drop it later anyway)
ERROR_WAIT = 2.0


class _Closed(Exception):
    pass


class _Ended(Exception):
    """The stream ends with an error already sent (a slow reader, a stream past its longest)."""


class Stream:
    def __init__(self, ws: WebSocket, st) -> None:
        self.ws = ws
        self.st = st
        self.settings = st.settings
        self.rid = ws.scope.get("state", {}).get("request_id", "")
        self.closed = False
        self.incoming: asyncio.Queue = asyncio.Queue()
        self.loop = asyncio.get_running_loop()
        self.deadline: float | None = None  # [monotonic s] the longest stream ends there

    async def send(self, msg: dict) -> None:
        """Send ``msg``, waiting while the client does not read (backpressure), at most
        ``stream_send_timeout_seconds``: then the stream ends with an error naming the cause."""
        if self.closed:
            raise _Closed()
        if self.deadline is not None and time.monotonic() > self.deadline and msg.get("type") != "error":
            await self.end(
                408,
                f"the stream ran longer than the service's limit of {self.settings.stream_max_seconds:g} s (setting stream_max_seconds)",
                "stream_too_long",
            )
        text = orjson.dumps(msg, option=orjson.OPT_SERIALIZE_NUMPY).decode()
        limit = self.settings.stream_send_timeout_seconds
        try:
            await asyncio.wait_for(self.ws.send_text(text), limit)
        except asyncio.TimeoutError:
            # the frame is in the transport's buffer; the error goes after it, then the close
            await self.end(
                408,
                f"the client read nothing for {limit:g} s (setting stream_send_timeout_seconds): the stream is ended",
                "slow_reader",
                wait=ERROR_WAIT * limit,
            )
        except (WebSocketDisconnect, RuntimeError, OSError):
            self.closed = True
            raise _Closed() from None

    async def end(self, status: int, detail: str, kind: str, wait: float | None = None) -> None:
        """Send the error ``detail`` and close the socket (code 1008, the reason), each waiting
        at most ``wait`` [s] for the client to read; raises _Ended."""
        wait = wait or self.settings.stream_send_timeout_seconds
        deadline = time.monotonic() + wait
        text = orjson.dumps({"type": "error", "status": status, "detail": detail, "error_type": kind}).decode()
        try:
            await asyncio.wait_for(self.ws.send_text(text), wait)
            await asyncio.wait_for(self.ws.close(code=1008, reason=detail[:120]), max(0.1, deadline - time.monotonic()))
        except Exception:  # the client is gone, or never read again
            pass
        self.closed = True
        raise _Ended()

    async def error(self, status: int, detail, **extra) -> None:
        await self.send({"type": "error", "status": status, "detail": detail, **extra})

    async def engine_error(self, exc: EngineError, root: str) -> None:
        status, body = error_body(exc, self.rid, root)
        if "type" in body:  # worker_lost, memory_limit: the message's own "type" stays "error"
            body["error_type"] = body.pop("type")
        await self.error(status, body.pop("detail"), **body)

    def parse(self, text, root: str) -> object:
        """The JSON of a message, or BodyError naming the field (app.errors.loads_body)."""
        if len(text) > self.settings.max_body_bytes:
            raise BodyError(
                [
                    {
                        "loc": [root],
                        "msg": f"message larger than {self.settings.max_body_bytes} bytes",
                        "type": "too_large",
                    }
                ]
            )
        return loads_body(text, root)

    async def receive_loop(self) -> None:
        try:
            while True:
                msg = await self.ws.receive()
                if msg["type"] == "websocket.disconnect":
                    break
                await self.incoming.put(msg.get("text") if msg.get("text") is not None else msg.get("bytes"))
        except (WebSocketDisconnect, RuntimeError, OSError):
            pass
        # the client is gone; cancelled (the stream ended) the socket is still open and run closes it:
        # marking it closed then left a stream that failed after its receiver's end (the 500) never closed
        self.closed = True
        await self.incoming.put(_CLOSED)

    async def run(self) -> None:
        wait = self.settings.stream_first_message_seconds
        try:
            first = await asyncio.wait_for(self.ws.receive(), wait)
        except asyncio.TimeoutError:
            try:
                await self.end(
                    408,
                    f"no first message within {wait:g} s (setting stream_first_message_seconds)",
                    "first_message_timeout",
                )
            except _Ended:
                return
        except (WebSocketDisconnect, RuntimeError):
            return
        if first["type"] == "websocket.disconnect":
            return
        self.deadline = time.monotonic() + self.settings.stream_max_seconds
        try:
            try:
                data = self.parse(
                    first.get("text") if first.get("text") is not None else first.get("bytes") or b"", "body"
                )
                req = StreamRequest.model_validate(data)
            except ValidationError as exc:
                return await self.error(422, _validation_detail(exc, "body"))
            except BodyError as exc:
                return await self.error(422, exc.detail)
            if req.chunk > self.settings.max_chunk:
                return await self.error(
                    422,
                    [
                        {
                            "loc": ["body", "chunk"],
                            "msg": f"chunk must be at most {self.settings.max_chunk}",
                            "type": "less_than_equal",
                        }
                    ],
                )
            if isinstance(req.pace, float) and req.pace < self.settings.stream_min_pace:
                msg = (
                    f"pace must be at least {self.settings.stream_min_pace:g} times real time (setting stream_min_pace)"
                )
                return await self.error(422, [{"loc": ["body", "pace"], "msg": msg, "type": "greater_than_equal"}])
            try:
                prep = await prepare(req, self.st.catalog, self.settings, self.st.models, require_model=False)
                missing = prep.missing(self.settings.identify_on_first_use)
                if missing is not None and not missing.first_use:
                    raise missing
            except EngineError as exc:
                return await self.engine_error(exc, "body")
            speed = self.speed(req)
            if speed is not None and prep.plan.duration() / speed > self.settings.stream_max_seconds:
                msg = f"at pace {speed:g} this walk of {prep.plan.duration():g} s streams longer than the service's limit of {self.settings.stream_max_seconds:g} s (setting stream_max_seconds)"
                return await self.error(422, [{"loc": ["body", "pace"], "msg": msg, "type": "stream_too_long"}])
            if missing is not None:
                if not await self.identify_first(req.robot, prep):
                    return
                try:
                    prep = replace(
                        prep,
                        model=active_model(
                            self.st.models, prep.engine, prep.params, prep.plan.sampling_period, prep.model_class
                        ),
                    )
                    if prep.missing(False) is not None:
                        raise prep.missing(False)
                except EngineError as exc:
                    return await self.engine_error(exc, "body")
            if self.st.streams >= self.settings.max_streams:
                return await self.error(
                    503, f"{self.st.streams} streams running, the limit; retry later", retry_after=1
                )
            self.st.streams += 1
            receiver = asyncio.create_task(self.receive_loop())
            try:
                if is_online(prep.engine) and not prep.include:
                    await self.online(prep, req)
                else:
                    await self.offline(prep, req)
            except EngineError as exc:
                await self.engine_error(exc, "body")
            except Busy as exc:
                await self.error(503, str(exc), retry_after=exc.retry_after)
            finally:
                self.st.streams -= 1
                receiver.cancel()
        except (_Closed, _Ended):
            return
        except Exception:
            log.exception("stream %s failed", self.rid)
            try:
                await self.error(500, "internal server error", request_id=self.rid)
            except _Closed:
                pass
        finally:
            if not self.closed:
                try:
                    await self.ws.close()
                except Exception:
                    pass

    # ------------------------------------------------------------------ first use
    async def identify_first(self, name: str, prep) -> bool:
        """Identify the robot (or join its running identification), relaying the progress.

        The identification is a job of the service (it goes on, and its model is kept, if this
        client leaves); returns whether it succeeded (False: the error was sent).
        """
        ident, _ = start_identification(self.st, name, prep.robot, self.settings.identify_plans, 0, self.rid, self.loop)
        await self.send(
            {
                "type": "progress",
                "fraction": 0.0,
                "message": f"robot {name!r} has no quadratic model yet: identifying it (job {ident.id})",
            }
        )
        seen = None
        while ident.state in ("queued", "running"):
            if self.closed:
                raise _Closed()
            now = (round(ident.progress, 3), ident.messages[-1] if ident.messages else "")
            if now != seen:
                seen = now
                await self.send({"type": "progress", "fraction": now[0], "message": f"identification: {now[1]}"})
            await asyncio.sleep(IDENTIFY_POLL)
        if ident.state != "done":
            status, body = ident.error or (409, {"detail": f"the identification of {name!r} was {ident.state}"})
            await self.error(status, body.get("detail", body), job=ident.id)
            return False
        await self.send({"type": "progress", "fraction": 1.0, "message": f"identification done (job {ident.id})"})
        return True

    # ------------------------------------------------------------------ pacing
    def speed(self, req: StreamRequest) -> float | None:
        if req.pace == "fast":
            return None
        return 1.0 if req.pace == "realtime" else float(req.pace)

    async def pace(self, t0: float, sample_time: float, speed: float | None) -> None:
        if speed is None:
            return
        due = t0 + sample_time / speed
        while not self.closed:
            wait = due - time.monotonic()
            if wait <= 0 or not self.incoming.empty():
                return
            await asyncio.sleep(min(wait, 0.05))

    def _started(self, timeline, prep, chunk: int, online: bool) -> dict:
        plan = timeline.plan
        return {
            "type": "started",
            "robot": prep.robot_name,
            "engine": prep.engine,
            "online": online,
            "n_samples": timeline.n_samples,
            "sampling_period": plan.sampling_period,
            "chunk": chunk,
            "model": prep.model.info.to_json() if prep.model else None,
            "model_class": prep.model.info.model_class if prep.model else None,
            "footsteps": [
                {**f.to_dict(), "lift_off": ft.lift_off, "touch_down": ft.touch_down}
                for f, ft in zip(plan.footsteps, timeline.footstep_timing)
            ],
            "support_polygons": [p.to_dict() for p in timeline.polygons],
        }

    @staticmethod
    def _samples(c) -> dict:
        return {"type": "samples", "k0": c.k0, "t": c.t, "com": c.com, "zmp": c.zmp, "zmp_reference": c.zmp_reference}

    # ------------------------------------------------------------------ on-line engines
    async def online(self, prep, req: StreamRequest) -> None:
        ex = self.st.stream_executor

        def build():
            return OnlineSession(
                prep.plan,
                prep.params,
                make_stepper(prep.engine, prep.params, prep.plan.sampling_period, prep.options, model=prep.model),
                engine=prep.engine,
                model=describe_model(
                    prep.model.model if prep.model else None, prep.model.info.to_json() if prep.model else None
                ),
            )

        session = await self.loop.run_in_executor(ex, build)
        await self.send(self._started(session.timeline, prep, req.chunk, True))
        speed = self.speed(req)
        t0 = time.monotonic()
        while not session.done:
            while not self.incoming.empty():
                msg = self.incoming.get_nowait()
                if msg is _CLOSED:
                    return
                await self.handle(session, msg, prep)
            chunk = await self.loop.run_in_executor(ex, session.next_chunk, req.chunk)
            await self.send(self._samples(chunk))
            await self.pace(t0, (chunk.k0 + chunk.n) * prep.plan.sampling_period, speed)
        pattern = await self.loop.run_in_executor(
            ex, session_pattern, session, prep.engine, None, prep.model.info.to_json() if prep.model else None
        )
        await self.send(
            {
                "type": "done",
                "n_samples": session.n_samples,
                "replans": list(session.replans),
                "metrics": pattern.metrics,
            }
        )

    async def handle(self, session: OnlineSession, text, prep) -> None:
        try:
            data = self.parse(text, "replan")
            msg = ReplanMessage.model_validate(data)
        except ValidationError as exc:
            return await self.error(422, _validation_detail(exc, "replan"))
        except BodyError as exc:
            return await self.error(422, exc.detail)
        try:
            check_steps(
                len(msg.footsteps) if msg.footsteps is not None else None,
                msg.walk.steps if msg.walk else None,
                self.settings,
            )

            def replan():
                if msg.footsteps is not None:
                    fs = [f.to_engine() for f in msg.footsteps]
                else:
                    w = msg.walk
                    fs = continue_walk(
                        prep.params,
                        session.plan.footsteps,
                        session.locked_footsteps(),
                        w.steps,
                        w.stride,
                        w.width,
                        w.turn,
                        w.lateral,
                    )
                # the service's limit, as for the first plan (app.plans): the session bounds the samples by
                # the robot's max_samples only, and a replan past this setting was a 500 once taken
                check_sample_limit(
                    FootstepPlan(tuple(fs), session.plan.timing, session.plan.sampling_period),
                    self.settings.max_samples,
                    by_footsteps=msg.footsteps is not None,
                )
                return session.replan(fs)

            from_k = await self.loop.run_in_executor(self.st.stream_executor, replan)
        except EngineError as exc:
            return await self.engine_error(exc, "replan")
        tl = session.timeline
        await self.send(
            {
                "type": "replanned",
                "from_k": from_k,
                "n_samples": tl.n_samples,
                "footsteps": [
                    {**f.to_dict(), "lift_off": ft.lift_off, "touch_down": ft.touch_down}
                    for f, ft in zip(tl.plan.footsteps, tl.footstep_timing)
                ],
                "support_polygons": [p.to_dict() for p in tl.polygons],
            }
        )

    # ------------------------------------------------------------------ other engines
    async def offline(self, prep, req: StreamRequest) -> None:
        """An engine without a stepper (or a whole-body pattern): computed in the worker pool
        (a closed socket cancels the task: it stops, or its worker is replaced), then sent in chunks."""
        from engine.planning.timeline import build_timeline

        timeline = build_timeline(prep.plan, prep.params)
        await self.send(self._started(timeline, prep, req.chunk, False))
        progress_q: asyncio.Queue = asyncio.Queue()

        def relay(_token, fraction: float, message: str) -> None:  # the pool's reader thread
            self.loop.call_soon_threadsafe(progress_q.put_nowait, (float(fraction), str(message)))

        async def report(frac: float, message: str) -> None:
            if message != "started":  # the worker's own start, not the engine's progress
                await self.send({"type": "progress", "fraction": frac, "message": message})

        pool = self.st.pool
        pool.reserve()
        token = pool.new_token()
        try:
            fut = pool.submit_task(
                worker.compute_walk,
                *prep.worker_args(self.settings, token),
                token=token,
                timed=True,
                on_progress=relay,
            )
        except BaseException:
            pool.release()
            raise
        fut.add_done_callback(lambda _f: pool.release())
        answer = asyncio.wrap_future(fut)
        getter = inbox = None
        try:
            while not answer.done():
                getter = getter or asyncio.ensure_future(progress_q.get())
                inbox = inbox or asyncio.ensure_future(self.incoming.get())
                await asyncio.wait([answer, getter, inbox], return_when=asyncio.FIRST_COMPLETED)
                if getter.done():
                    frac, message = getter.result()
                    getter = None
                    await report(frac, message)
                if inbox.done():
                    msg, inbox = inbox.result(), None
                    if msg is _CLOSED:
                        return
                    await self.error(
                        422,
                        [
                            {
                                "loc": ["replan"],
                                "msg": f"engine {prep.engine!r} is not on-line: it cannot replan",
                                "type": "not_online",
                            }
                        ],
                    )
        finally:
            for t in (getter, inbox):
                if t is not None:
                    t.cancel()
            if not answer.done():
                pool.cancel(token)  # the client left (or the stream failed): its computation stops
        data = orjson.loads(outcome(answer.result()))
        # the pool answers the task only once its reader relayed every report the task put (app.pool),
        # and relay queues each on this loop ahead of the answer: the ones not sent yet are all here,
        # in progress_q or taken by a getter that completed while a replan was refused, and go out
        # before the first samples
        if getter is not None and getter.done() and not getter.cancelled():
            await report(*getter.result())
        while not progress_q.empty():
            await report(*progress_q.get_nowait())
        n = len(data["t"])
        speed = self.speed(req)
        t0 = time.monotonic()
        for k0 in range(0, n, req.chunk):
            k1 = min(n, k0 + req.chunk)
            await self.send(
                {
                    "type": "samples",
                    "k0": k0,
                    "t": data["t"][k0:k1],
                    "com": data["com"][k0:k1],
                    "zmp": data["zmp"][k0:k1],
                    "zmp_reference": data["zmp_reference"][k0:k1],
                }
            )
            await self.pace(t0, k1 * prep.plan.sampling_period, speed)
        extra = {k: data[k] for k in ("joints", "zmp_multibody") if k in data}
        await self.send({"type": "done", "n_samples": n, "replans": [], "metrics": data["metrics"], **extra})


def origin_allowed(ws: WebSocket, allowed: list[str]) -> bool:
    """Whether the page that opens this WebSocket may: no Origin (not a browser), the service's
    own origin (its Host), or one of ``allowed`` ('*': any)."""
    origin = ws.headers.get("origin")
    if origin is None or "*" in allowed:
        return True
    norm = origin.rstrip("/").lower()
    if norm in (o.rstrip("/").lower() for o in allowed):
        return True
    host = (ws.headers.get("host") or "").lower()
    return bool(host) and urlsplit(norm).netloc == host


@router.websocket("/walks/stream")
async def walk_stream(ws: WebSocket):
    st = state(ws)
    if not origin_allowed(ws, st.settings.ws_allowed_origins):
        await ws.close(
            code=1008, reason="cross-origin WebSocket refused (setting ws_allowed_origins)"
        )  # before accept: HTTP 403
        return
    await ws.accept()
    await Stream(ws, st).run()
