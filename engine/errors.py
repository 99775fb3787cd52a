"""The engine's exceptions: one root, subclasses that carry the evidence.

Every error the engine raises on bad input or a failed computation derives from
:class:`EngineError`, so that the service maps them to HTTP errors in one place and a
command-line user gets one clear line. Each subclass keeps the facts that explain it
(which footstep, which sample, which residual) as attributes, not only in its message.

Every EngineError pickles with its evidence (whatever its ``__init__`` takes), so that it
crosses a process boundary as itself: a worker process sends the exception, and the service
maps it by class.
"""

from __future__ import annotations


def _rebuild(cls: type[EngineError], args: tuple, state: dict) -> EngineError:
    """An EngineError of class ``cls`` with its exception ``args`` and attributes ``state``, without calling its ``__init__``."""
    exc = cls.__new__(cls)
    Exception.__init__(exc, *args)
    exc.__dict__.update(state)
    return exc


class EngineError(Exception):
    """Root of every error raised by ``engine``.

    Attributes:
        field: dotted path of the input that is wrong (``"footsteps[3].yaw"``), or None.
    """

    # the attributes a subclass adds to its evidence: always, and only when not None
    EVIDENCE: tuple[str, ...] = ()
    EVIDENCE_IF_SET: tuple[str, ...] = ()

    def __init__(self, message: str, *, field: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.field = field

    def __reduce__(self):
        # BaseException pickles as cls(*args), which a subclass's own __init__ signature
        # refuses: rebuild from the attributes instead (message, field and the evidence)
        return _rebuild, (type(self), self.args, dict(self.__dict__))

    def evidence(self) -> dict:
        """The facts behind the error, JSON-ready (the service returns them as ``detail``): the
        message, the field, then the subclass's ``EVIDENCE`` and its set ``EVIDENCE_IF_SET`` attributes."""
        out = {"message": self.message}
        if self.field is not None:
            out["field"] = self.field
        out.update((name, getattr(self, name)) for name in self.EVIDENCE)
        out.update((name, v) for name in self.EVIDENCE_IF_SET if (v := getattr(self, name)) is not None)
        return out


class PlanError(EngineError):
    """A footstep plan or walk command that cannot be walked.

    Attributes:
        footstep: index of the offending footstep in the plan, or None.
    """

    EVIDENCE_IF_SET: tuple[str, ...] = ("footstep",)

    def __init__(self, message: str, *, field: str | None = None, footstep: int | None = None) -> None:
        super().__init__(message, field=field)
        self.footstep = footstep


class EnvelopeError(PlanError):
    """A plan outside the walking envelope (engine.planning.feasibility.check_envelope): the robot's, or the
    narrower one of the engine chosen to walk it (engine.robots.params.EngineEnvelope).

    Attributes:
        bound: the envelope's bound exceeded (``max_forward_speed``, ``min_single_support``, ...).
        limit: its value [m/s], [rad/s] or [s].
        value: the plan's [same unit].
        unit: the unit of both.
        engine: the engine whose own bound it is, or None (the robot's envelope: every engine's).
    """

    EVIDENCE = ("bound", "limit", "value", "unit")
    EVIDENCE_IF_SET = ("footstep", "engine")

    def __init__(
        self,
        message: str,
        *,
        bound: str,
        limit: float,
        value: float,
        unit: str,
        field: str | None = None,
        footstep: int | None = None,
        engine: str | None = None,
    ) -> None:
        super().__init__(message, field=field, footstep=footstep)
        self.bound = bound
        self.limit = limit
        self.value = value
        self.unit = unit
        self.engine = engine


class ParameterError(EngineError):
    """An engine or model parameter out of its valid range (weights, horizon, period)."""


class OptionError(ParameterError):
    """An engine option outside the bounds declared on its field (engine.engines.options), or
    beyond a service's own limit on it.

    Attributes:
        option: the option's name.
        bound: the bound in words ("a number in [0.05, 5]").
        minimum, maximum: the bound's interval, None for a choice.
        choices: the values of a choice option, else None.
        setting: the service setting whose limit the value exceeds, else None.
    """

    EVIDENCE = ("option", "bound")
    EVIDENCE_IF_SET = ("minimum", "maximum", "choices", "setting")

    def __init__(
        self,
        option: str,
        message: str,
        *,
        bound: str,
        minimum: float | None = None,
        maximum: float | None = None,
        choices: list[str] | None = None,
        setting: str | None = None,
    ) -> None:
        super().__init__(message, field=f"options.{option}")
        self.option = option
        self.bound = bound
        self.minimum = minimum
        self.maximum = maximum
        self.choices = choices
        self.setting = setting


class ModelError(EngineError):
    """A model that is malformed: wrong matrix shapes, an unstable block, a bad data file."""


class ModelNameError(ModelError):
    """A robot name that cannot name a model folder of the store (letters, digits, '_', '.', '-')."""


class ModelNotIdentifiedError(ModelError):
    """A robot without an identified quadratic system for the period and CoM height asked for.

    Attributes:
        robot: the robot's name.
        sampling_period: Ts asked for [s].
        model_class: the model class asked for (engine.models.store.MODEL_CLASSES), None: any.
    """

    EVIDENCE = ("robot", "sampling_period")
    EVIDENCE_IF_SET = ("model_class",)

    def __init__(self, robot: str, sampling_period: float, com_height: float, model_class: str | None = None) -> None:
        of_class = "" if model_class is None else f" of class {model_class!r}"
        super().__init__(
            f"robot {robot!r} has no identified quadratic system{of_class} for Ts = {sampling_period:g} s and CoM height {com_height:g} m;"
            f" identify it first (`quadgait identify --robot {robot}`, with the robot file's path for a robot file outside"
            " the project's robots/ folder; or an identification job), or use engine cart_table",
            field="model_class" if model_class is not None else "robot",
        )
        self.robot = robot
        self.sampling_period = sampling_period
        self.model_class = model_class


class UnknownModelVersionError(ModelError):
    """A model version the store does not hold.

    Attributes:
        robot: the robot's model name.
        version: the version asked for.
    """

    EVIDENCE = ("robot", "version")

    def __init__(self, robot: str, version: str) -> None:
        super().__init__(f"robot {robot!r} has no model version {version!r}", field="version")
        self.robot = robot
        self.version = version


class PromotionRefusedError(ModelError):
    """A promotion (or rollback) the model store refuses: the candidate's held-out fit does not beat the active one's.

    Attributes:
        robot: the robot's model name.
        version: the candidate version (None for a rollback).
        active: the active version it was compared with.
        score, active_score: their held-out RMS ratios (lower is better), None when unknown.
    """

    def __init__(
        self,
        robot: str,
        version: str | None,
        active: str | None,
        score: float | None,
        active_score: float | None,
        reason: str | None = None,
    ) -> None:
        if reason is None:
            reason = (
                f"model {version!r} of robot {robot!r} is not promoted: its held-out RMS ratio {_fmt(score)} does not beat"
                f" the active model {active!r}'s {_fmt(active_score)} (lower is better); force it to promote anyway"
            )
        super().__init__(reason, field="version")
        self.robot = robot
        self.version = version
        self.active = active
        self.score = score
        self.active_score = active_score

    def evidence(self) -> dict:
        out = super().evidence()
        out.update(
            robot=self.robot,
            version=self.version,
            active=self.active,
            held_out_ratio_rms=self.score,
            active_held_out_ratio_rms=self.active_score,
        )
        return out


def _fmt(v: float | None) -> str:
    return "(unknown)" if v is None else f"{v:.4f}"


class RobotError(EngineError):
    """A robot that cannot be loaded: unknown name, broken robot file, missing frames."""


class _UnknownName(EngineError):
    """Base of the errors for a name that is not known: the message and the evidence list the known ones.

    Attributes:
        name: the name asked for.
        known: the names that are known.
    """

    EVIDENCE = ("known",)

    what = "name"

    def __init__(self, name: str, known: list[str]) -> None:
        super().__init__(f"unknown {self.what} {name!r}; known {self.what}s: {', '.join(known)}", field=self.what)
        self.name = name
        self.known = list(known)


class UnknownRobotError(_UnknownName, RobotError):
    """A robot name that the registry does not know."""

    what = "robot"


class UnknownEngineError(_UnknownName, EngineError):
    """An engine name that does not exist."""

    what = "engine"


class IKError(EngineError):
    """Whole-body inverse kinematics that did not reach its targets.

    Attributes:
        sample: index of the sample where it failed.
        footstep: index of the footstep being walked then, or None.
        residual: the task residual reached [m].
    """

    EVIDENCE = ("sample", "residual")
    EVIDENCE_IF_SET: tuple[str, ...] = ("footstep",)

    def __init__(self, message: str, *, sample: int, residual: float, footstep: int | None = None) -> None:
        super().__init__(message, field="footsteps" if footstep is not None else None)
        self.sample = sample
        self.footstep = footstep
        self.residual = residual


class ConvergenceError(EngineError):
    """An iterative computation (Riccati, optimiser, identification) that did not converge.

    Attributes:
        residual: the residual reached when it stopped (None: not finite, see DivergenceError).
        iterations: how many iterations it ran.
    """

    # annotated: subclasses (DivergenceError) extend the evidence
    EVIDENCE: tuple[str, ...] = ("residual",)
    EVIDENCE_IF_SET: tuple[str, ...] = ("iterations",)

    def __init__(self, message: str, *, residual: float, iterations: int | None = None) -> None:
        super().__init__(message)
        # None only where a subclass reports a non-finite residual as JSON null (DivergenceError)
        self.residual: float | None = residual
        self.iterations = iterations


class DivergenceError(ConvergenceError):
    """An engine whose model ZMP left its stated bound, or whose state stopped being finite.

    Mapped as its parent (HTTP 422 ``convergence_error``): the engine returns this instead of
    a pattern that would not walk.

    Attributes:
        engine: the engine's name.
        model: what model it ran (robot, class, version when known).
        sample: the first sample k that left the bound.
        value: |p_model - p_ref| there [m] (inf: a non-finite state).
        bound: the bound [m].
    """

    EVIDENCE = ("residual", "engine", "model", "sample", "value", "bound")

    def __init__(self, engine: str, model: str, sample: int, value: float, bound: float) -> None:
        what = "a non-finite state" if not value < float("inf") else f"|p_model - p_ref| = {value * 1e3:.1f} mm"
        super().__init__(
            f"engine {engine} diverged with the quadratic system {model}: at sample {sample} its model ZMP has {what},"
            f" beyond the bound of {bound * 1e3:g} mm; no pattern is returned (try another model_class or engine)",
            residual=value,
        )
        finite = value < float("inf")  # False for inf and NaN
        self.engine, self.model, self.sample, self.bound = engine, model, int(sample), float(bound)
        self.value = float(value) if finite else None  # JSON-ready
        self.residual = self.value


class CancelledError(EngineError):
    """A computation stopped because its caller asked it to (a cancelled job, a closed stream)."""


class ExportError(EngineError):
    """A pattern that cannot be written in the format asked for (an unknown format, or a part it lacks).

    Attributes:
        format: the format asked for (``"csv"``, ``"joints.csv"``, ``"mcap"``, ``"json"``).
        part: the pattern's part that is missing (``"joints"``), or None for an unknown format.
    """

    EVIDENCE = ("format",)
    EVIDENCE_IF_SET = ("part",)

    def __init__(self, message: str, *, format: str, part: str | None = None) -> None:
        super().__init__(message, field="format")
        self.format = format
        self.part = part
