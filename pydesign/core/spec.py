"""Stage 1 -- spec: the TOML design file, validated by a schema.

Unknown keys are rejected; every error names the key (``modes.2.C``) and,
for TOML syntax errors, the line. See ``examples/fuser.toml`` (thermal RC
network) and ``examples/toy.toml``; a raw state-space model uses
``[statespace]`` with per-mode ``A``/``B`` instead of ``[thermal]``.
"""
from __future__ import annotations

import hashlib
import math
import re
import tomllib
from pathlib import Path
from typing import Annotated, ClassVar, Literal, Optional, Union

from pydantic import (BaseModel, ConfigDict, Field, ValidationError, field_validator, model_serializer,
                      model_validator)

from ..errors import DesignError

C_KEYWORDS = frozenset("""auto break case char const continue default do double else enum extern
float for goto if inline int long register restrict return short signed sizeof static struct
switch typedef union unsigned void volatile while _Bool _Complex _Imaginary main""".split())
_IDENT = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,30}\Z")
_TEXT = re.compile(r"[\x20-\x7e]{0,64}\Z")

# Values far beyond anything thermal: they make the numerics meaningless.
HUGE = 1e12


def _ident(v: str) -> str:
    if not isinstance(v, str) or not _IDENT.match(v):
        raise ValueError(f"{v!r} is not a C identifier (letter first, then letters, digits, _; at most 31)")
    if v in C_KEYWORDS:
        raise ValueError(f"{v!r} is a C keyword")
    return v


def _text(v: str) -> str:
    if not _TEXT.match(v) or "*/" in v or "/*" in v:
        raise ValueError(f"{v!r} must be printable ASCII of at most 64 characters without comment markers")
    return v


def _finite(v: float) -> float:
    if not math.isfinite(v) or abs(v) > HUGE:
        raise ValueError(f"{v} is not a finite number of sensible size (|x| <= {HUGE:g})")
    return v


Ident = Annotated[str, Field(), ]
Num = Annotated[float, Field(allow_inf_nan=False, ge=-HUGE, le=HUGE)]
Pos = Annotated[float, Field(gt=0, allow_inf_nan=False, le=HUGE)]
NonNeg = Annotated[float, Field(ge=0, allow_inf_nan=False, le=HUGE)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, strict=True)


class _Canonical(_Strict):
    """A section whose optional keys added after the first release are left
    out of the dump while they hold their default (``omit_when``: field ->
    default), so the canonical dump (the hash of a dict spec) of a design
    that does not use them stays what it was."""

    omit_when: ClassVar[dict[str, object]] = {}

    @model_serializer(mode="wrap")
    def _dump(self, handler):
        d = handler(self)
        if isinstance(d, dict):
            for key, default in self.omit_when.items():
                if getattr(self, key) == default:
                    d.pop(key, None)
        return d


class Coupling(_Strict):
    """Conductance ``g`` [W/K] between nodes ``a`` and ``b`` (paper R_ij)."""

    a: str
    b: str
    g: NonNeg


class InputSignal(_Strict):
    """Schema of an input of the observer (``[[statespace.inputs]]``, and
    the base of ``[[thermal.heaters]]``): name, unit, declared range (used
    for the state bounds) and optionally a fixed number of fraction bits.
    The model's frozen copy is :class:`pydesign.core.model.SignalRange`."""

    name: str
    unit: str = "1"
    min: Num
    max: Num
    frac_bits: Optional[int] = Field(default=None, ge=0, le=30)

    _n = field_validator("name")(_ident)
    _u = field_validator("unit")(_text)

    @model_validator(mode="after")
    def _range(self):
        if not self.min < self.max:
            raise ValueError(f"input {self.name}: min must be below max")
        return self


class Heater(InputSignal):
    """A heater input: its power [unit] heats ``node`` with ``gain``."""

    node: str
    gain: NonNeg = 1.0
    min: Num = 0.0
    unit: str = "W"


class Thermal(_Strict):
    """Lumped RC network (paper eq. 4); node 0 is the sensed, estimated one."""

    nodes: list[str] = Field(min_length=1, max_length=39)   # + the sensor: 40 states
    C: list[Pos]
    loss: list[NonNeg]
    couplings: list[Coupling] = []
    heaters: list[Heater] = Field(min_length=1, max_length=8)

    _n = field_validator("nodes")(lambda v: [_ident(x) for x in v])

    @model_validator(mode="after")
    def _shapes(self):
        n = len(self.nodes)
        if len(set(self.nodes)) != n:
            raise ValueError("node names must be unique")
        for key in ("C", "loss"):
            if len(getattr(self, key)) != n:
                raise ValueError(f"{key} has {len(getattr(self, key))} entries for {n} nodes")
        names = set(self.nodes)
        for c in self.couplings:
            if c.a not in names or c.b not in names or c.a == c.b:
                raise ValueError(f"coupling {c.a}-{c.b} must join two different declared nodes")
        hs = [h.name for h in self.heaters]
        if len(set(hs)) != len(hs):
            raise ValueError("heater names must be unique")
        for h in self.heaters:
            if h.node not in names:
                raise ValueError(f"heater {h.name} heats unknown node {h.node!r}")
        return self


class StateSpace(_Strict):
    """Raw state space: states are temperature deviations from ambient [K];
    ``C`` (1 x n) is common to all modes; ``estimate`` names the state
    whose temperature is estimated."""

    states: list[str] = Field(min_length=1, max_length=40)
    C: list[list[Num]]
    estimate: str
    inputs: list[InputSignal] = Field(min_length=1, max_length=8)

    _n = field_validator("states")(lambda v: [_ident(x) for x in v])

    @model_validator(mode="after")
    def _shapes(self):
        n = len(self.states)
        if len(set(self.states)) != n:
            raise ValueError("state names must be unique")
        if len(self.C) != 1 or len(self.C[0]) != n:
            raise ValueError(f"C must be 1 x {n}")
        if self.estimate not in self.states:
            raise ValueError(f"estimate {self.estimate!r} is not a declared state")
        return self


class Mode(_Canonical):
    """An operation mode. Thermal models may override per node ``C``,
    ``loss``, ``heater_gain``, add/replace ``couplings`` and give the
    sensor lag in this mode ``sensor_T`` [s] (default ``[sensor] T``: a
    thermistor whose contact with the roller changes with the mode, e.g.
    rotating); raw models give ``A`` (n x n, 1/s) and ``B`` (n x m)."""

    name: str
    C: dict[str, Pos] = {}
    loss: dict[str, NonNeg] = {}
    heater_gain: dict[str, NonNeg] = {}
    couplings: list[Coupling] = []
    A: Optional[list[list[Num]]] = None
    B: Optional[list[list[Num]]] = None
    sensor_T: Optional[Pos] = None

    omit_when: ClassVar[dict[str, object]] = {"sensor_T": None}

    _n = field_validator("name")(_ident)

    @field_validator("A", "B")
    @classmethod
    def _fin(cls, v):
        if v is not None:
            for row in v:
                for x in row:
                    _finite(x)
        return v


class SensorAdc(_Strict):
    """``[sensor.adc]``: the sensor's linear ADC, for the header's
    ``<PREFIX>_Y_FROM_ADC(counts)``: ``bits`` (counts 0 .. 2^bits - 1) and
    ``span = [T0, T1]``, the temperature [degC] at count 0 and at full
    scale (``T1 < T0`` for a falling characteristic, e.g. an NTC divider)."""

    bits: int = Field(ge=2, le=24)
    span: list[Num] = Field(min_length=2, max_length=2)

    @model_validator(mode="after")
    def _span(self):
        if self.span[0] == self.span[1]:
            raise ValueError(f"sensor.adc.span = {list(self.span)}: the temperatures at count 0 and at full "
                             "scale must differ")
        return self


class Sensor(_Canonical):
    """The temperature sensor: lag ``T`` [s] and DC gain ``gain`` [1]
    (``T dy/dt = gain * dtheta - y`` in deviations from ambient; eq. 5 has
    ``gain = 1``; thermal models), a constant ``offset`` [K] of the reading
    (``reading = ambient + y + offset``; the observer's innovation uses the
    reading minus the offset, rounded to Q(f_T); default 0), its reading
    range [degC] (used for the state bounds) and optionally its ADC
    (``adc``, :class:`SensorAdc`). ``T2`` [s] (thermal models, default
    none) adds a second sensor pole in series: ``T ds/dt = gain dtheta - s``,
    ``T2 dy/dt = s - y`` (a thermistor inside a housing; per-mode
    ``sensor_T`` applies to the first stage)."""

    T: Optional[Pos] = None
    T2: Optional[Pos] = None
    gain: float = Field(default=1.0, gt=0.25, le=4.0, allow_inf_nan=False)
    offset: float = Field(default=0.0, ge=-50.0, le=50.0, allow_inf_nan=False)
    min: Num = -20.0
    max: Num = 300.0
    adc: Optional[SensorAdc] = None

    omit_when: ClassVar[dict[str, object]] = {"adc": None, "offset": 0.0, "T2": None}

    @model_validator(mode="after")
    def _range(self):
        if not self.min < self.max:
            raise ValueError("sensor min must be below max")
        return self



class Disturbance(_Strict):
    """Offset-free estimation: an extra, slowly varying heat-flux state on
    ``node``, ``w`` [K] (``C dtheta/dt += G0 w``, ``dw/dt = 0``; ``G0`` the
    node's base loss + couplings [W/K], so ``w`` is the warming of its
    surroundings that the flux is equivalent to) which the observer
    estimates, so steady model errors (losses, heater efficiency) do not
    bias the estimate. Thermal models only."""

    node: str

    _n = field_validator("node")(_ident)


class Ambient(_Strict):
    """Ambient temperature [degC]: a configured constant or a runtime input
    (then the last element of the C API's ``u``)."""

    source: Literal["constant", "runtime"] = "constant"
    value: Num = 25.0
    min: Num = 0.0
    max: Num = 45.0

    @model_validator(mode="after")
    def _range(self):
        if not self.min <= self.value <= self.max:
            raise ValueError("ambient value must lie in [min, max]")
        return self


class Ellipse(_Strict):
    type: Literal["ellipse"]
    c: Pos
    ra: Pos
    rb: Pos


class Disk(_Strict):
    type: Literal["disk"]
    center: Num
    radius: Pos


class HalfPlane(_Strict):
    type: Literal["halfplane"]
    alpha: Num


class Intersection(_Strict):
    type: Literal["intersection"]
    parts: list[Annotated[Union[Ellipse, Disk, HalfPlane], Field(discriminator="type")]] = Field(min_length=1)


RegionSpec = Annotated[Union[Ellipse, Disk, HalfPlane, Intersection], Field(discriminator="type")]


class DesignOpts(_Strict):
    """``[design]``: how the gains are chosen.

    objective "h2" (accuracy) needs ``process_noise`` (std per sampling step
    [K] of every model state, sensor state and any extra states included;
    its length is checked against the model at design time) and
    ``sensor_noise`` (measurement std [degC], > 0); ``h2_aggregate`` sums
    ("sum") or maximises ("max") the per-mode H2 costs."""

    method: Literal["discrete", "continuous"] = "discrete"
    objective: Literal["min_gain", "feasibility", "h2"] = "min_gain"
    margin: float = Field(default=1e-6, gt=0, lt=1)
    solver: Literal["CLARABEL", "SCS"] = "CLARABEL"
    process_noise: Optional[list[NonNeg]] = Field(default=None, min_length=1, max_length=64)
    sensor_noise: Optional[Pos] = None
    h2_aggregate: Literal["sum", "max"] = "sum"

    @model_validator(mode="after")
    def _h2(self):
        if self.objective == "h2":
            missing = [k for k in ("process_noise", "sensor_noise") if getattr(self, k) is None]
            if missing:
                raise ValueError(f"objective 'h2' needs {' and '.join(missing)} "
                                 f"(process noise std per step for each model state [K], "
                                 f"sensor noise std [degC])")
            if self.method != "discrete":
                raise ValueError("objective 'h2' needs method 'discrete'")
        return self


class FixedPoint(_Strict):
    """Word lengths [bits] and scaling of the fixed-point realization."""

    state_bits: int = Field(default=32, ge=8, le=32)
    coef_bits: int = Field(default=32, ge=4, le=32)
    # "row": one shift per row; "matrix": one per matrix; "split"
    # (quantize.py, pd_fixed.h "Innovation form"): the innovation y - x_s as
    # an operand and the model part and the gain part of each row scaled
    # separately (the sensor must read one state, C = e_s).
    scaling: Literal["row", "matrix", "split"] = "row"
    # "shift": x+ = F x + G w.  "delta": x+ = x + ((F - I) x + G w), with
    # (F - I) stored at a finer scale: better when poles sit near z = 1.
    realization: Literal["shift", "delta"] = "shift"
    temperature_frac_bits: int = Field(default=16, ge=0, le=22)
    # How the state bounds (hence the integer bits of each state) are proven
    # for a switched observer: "ellipsoid" (common invariant ellipsoids,
    # seconds) or "polytope" (a verified invariant polytope and a lookahead,
    # about 2x tighter for the fuser, ~6 s of CPU) or "auto" (the polytope
    # for a switched observer of at most quantize.POLYTOPE_AUTO_MAX_STATES
    # states, ellipsoids above: the polytope's cost grows steeply with the
    # dimension). One-mode observers use the exact l1 bound either way.
    state_bound: Literal["ellipsoid", "polytope", "auto"] = "ellipsoid"
    # How the coefficients are rounded: "nearest" each on its own, or "dc"
    # (quantize.dc_preserving): the integers chosen so the DC gain from
    # (u, y, ambient) to the estimate equals the float design's within
    # 1 LSB of the estimate in every mode, at no cost in the step.
    rounding: Literal["nearest", "dc"] = "nearest"


class COpts(_Strict):
    prefix: str = "observer"

    _p = field_validator("prefix")(_ident)


class Spec(_Strict):
    """The whole design file."""

    name: str = "observer"
    Ts: Pos
    thermal: Optional[Thermal] = None
    statespace: Optional[StateSpace] = None
    modes: list[Mode] = Field(min_length=1, max_length=16)
    sensor: Sensor = Sensor()
    disturbance: Optional[Disturbance] = None
    ambient: Ambient = Ambient()
    region: RegionSpec
    design: DesignOpts = DesignOpts()
    fixed_point: FixedPoint = FixedPoint()
    c: COpts = COpts()

    _t = field_validator("name")(_text)

    @model_validator(mode="after")
    def _kind(self):
        if (self.thermal is None) == (self.statespace is None):
            raise ValueError("give exactly one of [thermal] or [statespace]")
        names = [m.name for m in self.modes]
        if len(set(names)) != len(names):
            raise ValueError("mode names must be unique")
        if self.thermal is not None:
            if self.sensor.T is None:
                raise ValueError("sensor.T (sensor lag [s]) is required for a thermal model")
            nodes, heaters = set(self.thermal.nodes), {h.name for h in self.thermal.heaters}
            dist = self.disturbance
            if dist is not None:
                if dist.node not in nodes:
                    raise ValueError(f"disturbance.node {dist.node!r} is not a declared node")
                if f"{dist.node}_flux" in nodes or f"{dist.node}_flux" == "sensor":
                    raise ValueError(f"disturbance state name {dist.node}_flux clashes with a node")
            for m in self.modes:
                if m.A is not None or m.B is not None:
                    raise ValueError(f"mode {m.name}: A/B belong to a [statespace] model")
                for key, allowed in (("C", nodes), ("loss", nodes), ("heater_gain", heaters)):
                    bad = set(getattr(m, key)) - allowed
                    if bad:
                        raise ValueError(f"mode {m.name}: {key} names unknown {sorted(bad)}")
                for c in m.couplings:
                    if c.a not in nodes or c.b not in nodes or c.a == c.b:
                        raise ValueError(f"mode {m.name}: coupling {c.a}-{c.b} must join two declared nodes")
        else:
            if self.disturbance is not None:
                raise ValueError("disturbance needs a [thermal] model (add the state to [statespace])")
            if self.sensor.gain != 1.0:
                raise ValueError("sensor.gain belongs to a [thermal] model (scale C of [statespace])")
            if self.sensor.T2 is not None:
                raise ValueError("sensor.T2 belongs to a [thermal] model (add the state to [statespace])")
            ss = self.statespace
            n, mi = len(ss.states), len(ss.inputs)
            for m in self.modes:
                if m.C or m.loss or m.heater_gain or m.couplings or m.sensor_T is not None:
                    raise ValueError(f"mode {m.name}: thermal overrides need a [thermal] model")
                if m.A is None or m.B is None:
                    raise ValueError(f"mode {m.name}: A and B are required for a [statespace] model")
                if len(m.A) != n or any(len(r) != n for r in m.A):
                    raise ValueError(f"mode {m.name}: A must be {n} x {n}")
                if len(m.B) != n or any(len(r) != mi for r in m.B):
                    raise ValueError(f"mode {m.name}: B must be {n} x {mi}")
        return self


def _loc(loc: tuple) -> str:
    parts = [str(p) for p in loc if not str(p).startswith(("function-after", "tagged-union"))]
    # Drop discriminator tags pydantic puts into union locations.
    parts = [p for p in parts if p not in ("ellipse", "disk", "halfplane", "intersection")
             or parts.index(p) == 0]
    return ".".join(parts) or "spec"


def parse(text: str, source: str = "<spec>") -> Spec:
    """Validate TOML text; raise DesignError with one line on any problem."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise DesignError(f"{source}: TOML syntax error: {e}") from None
    except RecursionError:
        raise DesignError(f"{source}: TOML nested too deeply (arrays or tables inside each other); "
                          "a design file needs at most a few levels") from None
    return validate(raw, source)


def validate(raw: dict, source: str = "<spec>") -> Spec:
    """Validate a parsed design (the TOML's dict); DesignError, one line."""
    try:
        spec = Spec.model_validate(raw)
    except ValidationError as e:
        raise DesignError(f"{source}: {describe_errors(e)}") from None
    except RecursionError:
        raise DesignError(f"{source}: design nested too deeply") from None
    units_hint(spec, source)
    return spec


# ------------------------------------------------ error messages (one line)
def _unwrap(tp):
    """The _Strict model classes an annotation can hold (through Optional,
    list, dict, Annotated, Union)."""
    import typing

    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return [tp]
    out = []
    for a in typing.get_args(tp):
        out += _unwrap(a)
    return out


def _model_at(loc: tuple):
    """The model class holding the key at ``loc[-1]``, or None."""
    models = [Spec]
    for part in loc[:-1]:
        if isinstance(part, int) or str(part).startswith(("function-after", "tagged-union")):
            continue
        owners = [m for m in models if part in m.model_fields]
        if owners:
            models = [c for m in owners for c in _unwrap(m.model_fields[part].annotation)]
        else:  # a union's tag, e.g. region.ellipse
            models = [m for m in models if part in typing_literals(m)]
        if not models:
            return None
    return models[0] if len(models) == 1 else None


def typing_literals(m) -> tuple:
    """The values of a model's ``type`` Literal (region kinds), else ()."""
    import typing

    f = m.model_fields.get("type")
    return typing.get_args(f.annotation) if f is not None else ()


def _ALL_MODELS():
    return [c for c in list(globals().values()) if isinstance(c, type) and issubclass(c, _Strict)]


def describe_errors(e: ValidationError) -> str:
    """All unknown keys with a did-you-mean, else the first error and the
    locations of the others: one line."""
    import difflib

    errs = e.errors()
    extra = [x for x in errs if x["type"] == "extra_forbidden"]
    if extra:
        parts, implied = [], set()
        for x in extra:
            key, m = str(x["loc"][-1]), _model_at(x["loc"])
            keys = list(m.model_fields) if m is not None else \
                sorted({k for c in _ALL_MODELS() for k in c.model_fields})
            # A required key missing next to the unknown one is the likely meaning.
            missing = [str(y["loc"][-1]) for y in errs if y["type"] == "missing"
                       and y["loc"][:-1] == x["loc"][:-1]]
            close = difflib.get_close_matches(key, missing, n=1, cutoff=0.3) or \
                difflib.get_close_matches(key, keys, n=1, cutoff=0.6)
            parts.append(f"{_loc(x['loc'])}" + (f" (did you mean {close[0]!r}?)" if close else
                                                 f" (allowed: {', '.join(keys)})" if m is not None else ""))
            if close:
                implied.add(_loc(x["loc"][:-1] + (close[0],)))
        rest = [x for x in errs if x["type"] != "extra_forbidden" and _loc(x["loc"]) not in implied]
        more = f"; also {_loc(rest[0]['loc'])}: {_msg(rest[0])}" + \
            (f" (and {len(rest) - 1} more)" if len(rest) > 1 else "") if rest else ""
        word = "unknown key" if len(extra) == 1 else f"{len(extra)} unknown keys"
        return f"{word}: {', '.join(parts)}{more}"
    first = errs[0]
    more = f" (and {len(errs) - 1} more: {', '.join(_loc(x['loc']) for x in errs[1:4])}" \
        f"{', ...' if len(errs) > 4 else ''})" if len(errs) > 1 else ""
    return f"{_loc(first['loc'])}: {_msg(first)}{more}"


def _msg(err: dict) -> str:
    return err["msg"].removeprefix("Value error, ")


def units_hint(spec: Spec, source: str = "<spec>") -> None:
    """Refuse magnitudes that point to a unit slip before they surface as
    a misleading numerical error: heat capacities given in kJ/K make every
    node's time constant C/G shorter than the sampling period. Only
    designs the model would refuse anyway are caught: a node with
    C/G < Ts/2 puts a pole beyond 2/Ts (``A`` is similar to a symmetric
    matrix with diagonal -G/C), which ``model.build`` rejects as "Ts too long"."""
    th = spec.thermal
    if th is None:
        return
    taus = []
    for m in spec.modes:
        g = {n: m.loss.get(n, l) for n, l in zip(th.nodes, th.loss)}
        for c in list(th.couplings) + list(m.couplings):
            g[c.a] += c.g
            g[c.b] += c.g
        taus += [m.C.get(n, c) / g[n] for n, c in zip(th.nodes, th.C) if g[n] > 0]
    caps = list(th.C) + [c for m in spec.modes for c in m.C.values()]
    if taus and min(taus) < spec.Ts / 2 and max(caps) < 10.0 and min(taus) * 1000 >= 2 * spec.Ts:
        raise DesignError(f"{source}: thermal.C: heat capacities of at most {max(caps):g} J/K give node time "
                          f"constants C/G down to {min(taus):.3g} s, far below Ts = {spec.Ts:g} s: "
                          "capacities are in J/K (kJ/K values? multiply by 1000)")


def load(path: str | Path) -> tuple[Spec, str]:
    """Read and validate a design file. Returns ``(spec, sha256 hex)``."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise DesignError(f"{path}: cannot read design file ({e.strerror or e})") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise DesignError(f"{path}: design file is not UTF-8 text") from None
    return parse(text, p.name), hashlib.sha256(data).hexdigest()
