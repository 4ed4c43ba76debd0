"""Strict reading of configuration files: the YAML itself (:func:`read_yaml`), then every value (:class:`Reader`).

Every check raises :class:`~anc_audio.errors.RigError` with a one-line
message ``FILE: KEY.PATH: what is wrong``, quoting the bad value and its unit.
"""

import difflib
import numbers
import re
from pathlib import Path

import numpy as np
import yaml

from . import geometry
from .errors import RigError


class StrictLoader(yaml.SafeLoader):
    """YAML for configuration files: a key given twice is an error, and ``1.2e3`` or ``1e-3`` are numbers.

    PyYAML follows YAML 1.1, where a float needs a dot (``1e3`` is a string) and the last of two equal
    keys silently wins; a user's ``control:`` block written twice would lose half its settings.
    """

    def construct_mapping(self, node, deep=False):
        seen = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                first = seen.get(key)
            except TypeError:
                continue  # an unhashable key: the base class reports it
            if first is not None:
                raise yaml.constructor.ConstructorError(
                    None, None, f"key {key!r} given twice (first at line {first + 1})", key_node.start_mark)
            seen[key] = key_node.start_mark.line
        return super().construct_mapping(node, deep)


StrictLoader.add_implicit_resolver(  # YAML 1.2's floats: exponent without a dot, sign optional
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"))


def read_yaml(path, what):
    """Parse a UTF-8 YAML file with :class:`StrictLoader`.

    Raises
    ------
    RigError
        ``FILE: ...`` on one line: unreadable, not UTF-8 text, not valid YAML (with the line).
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise RigError(f"{path}: cannot read {what}: {exc.strerror}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise RigError(f"{path}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at line {line}): save the {what} "
                       "as UTF-8") from None
    if "\x00" in text:
        raise RigError(f"{path}: a binary file, not a {what} (YAML text)")
    try:
        return yaml.load(text, Loader=StrictLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        raise RigError(f"{path}: not valid YAML{where}: {getattr(exc, 'problem', exc)}") from None


class Reader:
    """Validates values from one configuration file, named `source` in messages."""

    def __init__(self, source):
        self.source = source

    def fail(self, key, message):
        """Raise the RigError for `key`."""
        where = f"{self.source}: {key}: " if key else f"{self.source}: "
        raise RigError(where + message)

    def mapping(self, value, key, required=(), optional=()):
        """A mapping with exactly the allowed keys; unknown keys are rejected with a suggestion."""
        if not isinstance(value, dict):
            self.fail(key, f"expected a mapping of keys, got {_kind(value)}")
        allowed = tuple(required) + tuple(optional)
        for k in value:
            if k not in allowed:
                near = difflib.get_close_matches(str(k), allowed, n=1)
                hint = f" (did you mean {near[0]!r}?)" if near else f" (allowed: {', '.join(allowed)})"
                self.fail(_join(key, k), f"unknown key {k!r}{hint}")
        for k in required:
            if k not in value or value[k] is None:
                self.fail(_join(key, k), "missing required key")
        return value

    def string(self, value, key):
        if not isinstance(value, str):
            self.fail(key, f"expected text, got {_kind(value)}")
        return value

    def name_or_index(self, value, key):
        """A device: a substring of its name, or its index."""
        if isinstance(value, bool) or not isinstance(value, (str, int)):
            self.fail(key, f"{value!r} must be a name substring or a device index")
        return value

    def choice(self, value, key, choices):
        if not isinstance(value, str) or value not in choices:
            self.fail(key, f"{value!r} is not one of: {', '.join(choices)}")
        return value

    def choice_list(self, value, key, choices):
        """A list of `choices` (each may repeat), as a tuple."""
        if not isinstance(value, (list, tuple)) or not value:
            self.fail(key, f"expected a list of {', '.join(choices)}, got {_kind(value)}")
        return tuple(self.choice(v, f"{key}[{i}]", choices) for i, v in enumerate(value))

    def number(self, value, key, unit, low=None, high=None, open_low=False):
        """A real number in [low, high] (or (low, high] with `open_low`), `unit` quoted in messages."""
        u = f" {unit}" if unit else ""
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            self.fail(key, f"expected a number in{u or ' plain units'}, got {_kind(value)}")
        value = float(value)
        if not np.isfinite(value):
            self.fail(key, f"{value}{u} is not finite")
        if low is not None and (value < low or (open_low and value == low)):
            self.fail(key, f"{value:g}{u} must be {'above' if open_low else 'at least'} {low:g}{u}")
        if high is not None and value > high:
            self.fail(key, f"{value:g}{u} must be at most {high:g}{u}")
        return value

    def boolean(self, value, key):
        if not isinstance(value, bool):
            self.fail(key, f"expected true or false, got {_kind(value)}")
        return value

    def integer(self, value, key, unit, low=None, high=None):
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            self.fail(key, f"expected a whole number of {unit}, got {_kind(value)}")
        self.number(value, key, unit, low, high)
        return int(value)

    def vector(self, value, key, unit, length):
        if not isinstance(value, (list, tuple)) or len(value) != length:
            self.fail(key, f"expected a list of {length} numbers in {unit}, got {_kind(value)}")
        return [self.number(v, f"{key}[{i}]", unit) for i, v in enumerate(value)]

    def channel(self, value, key, optional=False):
        """A 1-based device channel number."""
        if value is None and optional:
            return None
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            self.fail(key, f"expected a channel number (1, 2, ...), got {_kind(value)}")
        if value < 1:
            self.fail(key, f"channel {value} does not exist: channels are numbered from 1")
        return int(value)

    def channel_list(self, value, key):
        """Channel numbers given as a list whose items are numbers or ranges like '1-18'."""
        items = value if isinstance(value, list) else [value]
        out = []
        for i, item in enumerate(items):
            k = f"{key}[{i}]" if isinstance(value, list) else key
            if isinstance(item, str):
                lo, sep, hi = item.partition("-")
                if not (sep and lo.strip().isdigit() and hi.strip().isdigit()) or int(lo) > int(hi):
                    self.fail(k, f"{item!r} is not a channel range like '1-18'")
                out.extend(range(self.channel(int(lo), k), int(hi) + 1))
            else:
                out.append(self.channel(item, k))
        if not out:
            self.fail(key, "no channels given")
        return tuple(out)

    def positions(self, value, key, body):
        """Transducer positions: a list of [x, y, z] points and generators, or one generator.

        Generators are mappings with one key: ``arc``, ``contour`` or ``lattice``.
        """
        items = value if isinstance(value, list) else [value]
        blocks = []
        for i, item in enumerate(items):
            k = f"{key}[{i}]" if isinstance(value, list) else key
            if isinstance(item, list):
                blocks.append(np.asarray(self.vector(item, k, "m", length=3))[None])
            elif isinstance(item, dict):
                blocks.append(self._generator(item, k, body))
            else:
                self.fail(k, f"expected a point [x, y, z] in m or a generator, got {_kind(item)}")
        return np.concatenate(blocks, axis=0)

    def _generator(self, item, key, body):
        gens = ("arc", "contour", "lattice")
        self.mapping(item, key, optional=gens)
        if len(item) != 1:
            self.fail(key, f"a generator is one of {', '.join(gens)}, got {_kind(item)}")
        (name, spec), = item.items()
        k = f"{key}.{name}"
        if name == "arc":
            d = self.mapping(spec, k, required=("radius", "count"), optional=("start_deg", "stop_deg", "center"))
            return geometry.arc(self.number(d["radius"], f"{k}.radius", "m", low=0.0, open_low=True),
                                self.integer(d["count"], f"{k}.count", "points", low=1),
                                self.number(d.get("start_deg", 0.0), f"{k}.start_deg", "deg"),
                                self.number(d.get("stop_deg", 360.0), f"{k}.stop_deg", "deg"),
                                self.vector(d.get("center", [0, 0, 0]), f"{k}.center", "m", 3))
        if name == "contour":
            d = self.mapping(spec, k, required=("offset", "count"), optional=("z", "start_deg", "stop_deg"))
            if body.shape == "none":
                self.fail(k, "a contour follows the body, and the scene has none")
            if body.shape == "box" and any(body.rotation_deg[1:]):
                self.fail(k, "a contour needs a box rotated about z only")
            if body.shape not in ("box", "sphere"):
                self.fail(k, f"a contour follows a box's or a sphere's cross-section, not a {body.shape}'s: give "
                             "points, an arc or a lattice")
            return geometry.contour(body, self.number(d["offset"], f"{k}.offset", "m", low=0.0, open_low=True),
                                    self.integer(d["count"], f"{k}.count", "points", low=1),
                                    self.number(d.get("z", body.center[2]), f"{k}.z", "m"),
                                    self.number(d.get("start_deg", -180.0), f"{k}.start_deg", "deg"),
                                    self.number(d.get("stop_deg", 180.0), f"{k}.stop_deg", "deg"))
        d = self.mapping(spec, k, required=("counts",), optional=("offset", "size", "center", "rotation_deg"))
        counts = [self.integer(c, f"{k}.counts[{i}]", "points", low=1) for i, c in enumerate(
            d["counts"] if isinstance(d["counts"], list) and len(d["counts"]) == 3 else
            self.fail(f"{k}.counts", f"expected three point counts [nx, ny, nz], got {_kind(d['counts'])}"))]
        if ("offset" in d) == ("size" in d):
            self.fail(k, "give exactly one of offset (from the box body) or size")
        if "offset" in d:
            if body.shape != "box":
                self.fail(f"{k}.offset", "an offset lattice needs a box body; give size instead")
            off = self.number(d["offset"], f"{k}.offset", "m", low=0.0, open_low=True)
            return geometry.lattice(np.asarray(body.size) + 2 * off, counts, body.center, body.rotation_deg)
        size = self.vector(d["size"], f"{k}.size", "m", 3)
        return geometry.lattice(size, counts, self.vector(d.get("center", [0, 0, 0]), f"{k}.center", "m", 3),
                                self.vector(d.get("rotation_deg", [0, 0, 0]), f"{k}.rotation_deg", "deg", 3))


def _join(key, k):
    k = str(k) if re.fullmatch(r"[\w\-]+", str(k)) else repr(k)  # a key of spaces, dots or newlines: quoted
    return f"{key}.{k}" if key else k


def _kind(value):
    if value is None:
        return "nothing"
    if isinstance(value, (dict, list)):
        return f"{type(value).__name__} {value!r}"[:60]
    return f"{type(value).__name__} {value!r}"


def ranges(numbers):
    """1, 2, 3, 5, 7, 8 as '1-3, 5, 7-8': a channel list as a rig writes it (what Reader.channels reads)."""
    runs = []
    for n in sorted(numbers):
        if runs and n == runs[-1][1] + 1:
            runs[-1][1] = n
        else:
            runs.append([n, n])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in runs)


def defaults(d, cls):
    """``get(key, field=key)``: the mapping's value, else the default of the dataclass `cls`'s field (one
    source of every default: the dataclasses; a tuple default comes as a list, like YAML's)."""
    def get(key, field=None):
        default = cls.__dataclass_fields__[field or key].default
        return d.get(key, list(default) if isinstance(default, tuple) else default)
    return get
