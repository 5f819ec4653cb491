"""Quantities with units at the edges, SI inside.

One :mod:`pint` registry for the whole package; :func:`to_si` turns ``"15.52 um"``, ``"20 degC"``
or a :class:`pint.Quantity` into a float in SI base units, checking the dimension. It is the one
parser of the manifest, of both command lines and of the Python API: :func:`as_si` is its form for
function arguments (a bare number is already SI there), so ``fit_rh_law(curves, roughness="2.98 nm")``
and ``--roughness "2.98 nm"`` fail, when they fail, with the same message.
"""

from __future__ import annotations

from functools import lru_cache

from .errors import ManifestError

__all__ = ["registry", "to_si", "as_si", "to_angle", "format_si", "DIMENSIONS", "ACCEPTS"]

#: The sentence every public docstring uses for a parameter that goes through :func:`as_si`.
ACCEPTS = "a number in SI, a string with units or a pint Quantity"

#: A dimension's name -> the SI unit :func:`as_si` converts it to (a unit may be given directly too).
DIMENSIONS = {
    "length": "m",
    "volume": "m^3",
    "time": "s",
    "force": "N",
    "temperature": "K",
    "angle": "rad",
    "speed": "m/s",
    "acceleration": "m/s^2",
    "density": "kg/m^3",
    "surface_tension": "N/m",
    "stiffness": "N/m",
    "viscosity": "Pa*s",
    "molar_volume": "m^3/mol",
    "relative_humidity": "percent",
    "dimensionless": "",
}


def _is_quantity(value: object) -> bool:
    """A pint Quantity of any registry (duck-typed: pint is not imported for a float)."""
    return hasattr(value, "magnitude") and hasattr(value, "units") and hasattr(value, "to")


def _as_our_quantity(value):
    """``value`` as a Quantity of :func:`registry` (a Quantity of another registry is rebuilt from its
    magnitude and unit name: pint refuses to mix registries)."""
    ureg = registry()
    if isinstance(value, ureg.Quantity):
        return value
    return ureg.Quantity(value.magnitude, str(value.units))


@lru_cache(maxsize=1)
def registry():
    """The package's :class:`pint.UnitRegistry` (built once, lazily: it takes a few 100 ms)."""
    import pint

    ureg = pint.UnitRegistry(autoconvert_offset_to_baseunit=True)
    return ureg


def to_si(
    value: object,
    unit: str,
    *,
    key: str | None = None,
    require_unit: bool = True,
    example: str | None = None,
    error=ManifestError,
) -> float:
    """Convert ``value`` to a float in the SI unit ``unit``.

    Parameters
    ----------
    value
        A string with a unit (``"40 N/m"``), a :class:`pint.Quantity` (of any registry; an array
        Quantity gives an array), or a bare number when ``require_unit`` is false (taken to be in
        ``unit`` already).
    unit
        The SI unit wanted, e.g. ``"m"``, ``"N/m"``, ``"K"``, ``"s"``.
    key
        Name of the manifest key or option, for the error message.
    require_unit
        Refuse bare numbers (the manifest's rule: a quantity always says its unit).
    example
        An example value shown in the error message.
    error
        Exception class to raise.

    Returns
    -------
    float or ndarray
        The magnitude in ``unit`` (an array for an array Quantity).
    """
    ureg = registry()
    example = example or f'"1 {unit}"'
    if _is_quantity(value):
        return _quantity_to(value, unit, key=key, example=example, error=error)
    if isinstance(value, bool):
        raise error(f"expected a quantity in {unit}, got {value!r}", key=key, hint=f"e.g. {example}")
    if isinstance(value, (int, float)):
        if require_unit and unit not in ("", "1"):
            raise error(
                f"the number {value!r} has no unit",
                key=key,
                hint=f"write it with its unit, e.g. {example}",
            )
        return float(value)
    if not isinstance(value, str):
        raise error(
            f"expected a quantity string, got {type(value).__name__}", key=key, hint=f"e.g. {example}"
        )
    text = value.strip().replace("µ", "u").replace("μ", "u").replace("°", "deg")
    try:
        q = ureg.Quantity(text)
    except Exception as exc:  # pint raises many kinds; all mean "cannot parse"
        raise error(
            f"cannot parse {value!r} as a quantity ({exc})", key=key, hint=f"e.g. {example}"
        ) from None
    if not isinstance(q, ureg.Quantity):
        q = ureg.Quantity(float(q), "")
    if q.unitless and unit not in ("", "1"):  # a bare number ("120 deg" has a unit: it converts)
        if require_unit:
            raise error(f"{value!r} has no unit", key=key, hint=f"write it with its unit, e.g. {example}")
        return float(q.magnitude)
    try:
        return float(q.to(unit).magnitude)
    except Exception:
        raise error(f"{value!r} is not convertible to {unit}", key=key, hint=f"e.g. {example}") from None


def _quantity_to(value, unit: str, *, key, example, error):
    """A pint Quantity's magnitude in ``unit`` (float, or ndarray for an array), or ``error``."""
    try:
        q = _as_our_quantity(value).to(unit)
    except Exception:
        raise error(f"{str(value)!r} is not convertible to {unit}", key=key, hint=f"e.g. {example}") from None
    m = q.magnitude
    return float(m) if getattr(m, "ndim", 0) == 0 else m.astype(float)


def as_si(value: object, unit: str, name: str, *, error=None):
    """A function argument in SI: a number in SI, a string with units or a pint Quantity.

    The Python API's form of :func:`to_si` (the manifest's and the command lines' parser): a bare
    number (or a NumPy array) is taken to be in SI already and returned unchanged; ``"2.98 nm"`` and
    ``ureg.Quantity(2.98, "nm")`` are converted; ``None`` stays ``None`` (an optional argument).

    Parameters
    ----------
    value
        The argument.
    unit
        The SI unit wanted (``"m"``, ``"N/m"``, ``"K"``...) or a name of :data:`DIMENSIONS`
        (``"length"``...).
    name
        The parameter's name, shown in the error.
    error
        The exception class raised; default :class:`~afmpipe.core.errors.MetadataError`, the class of
        the command lines' option errors.

    Returns
    -------
    float, ndarray or None

    Raises
    ------
    MetadataError
        Naming the parameter, the value and the expected unit, for a value of another dimension or a
        string that is no quantity (the command lines' message).

    Examples
    --------
    >>> as_si("2.98 nm", "length", "roughness"), as_si(2.98e-9, "m", "roughness")
    (2.98e-09, 2.98e-09)
    >>> round(as_si("20 degC", "K", "temperature"), 2)
    293.15
    >>> as_si("3 s", "m", "roughness")
    Traceback (most recent call last):
    ...
    afmpipe.core.errors.MetadataError: roughness: '3 s' is not convertible to m -- e.g. "1 m"
    """
    if value is None:
        return None
    if type(value) is float:  # the common case, without touching pint
        return value
    if error is None:
        from .errors import MetadataError as error
    unit = DIMENSIONS.get(unit, unit)
    if _is_quantity(value) or isinstance(value, str):
        return to_si(value, unit, key=name, require_unit=False, error=error)
    if hasattr(value, "dtype") and hasattr(value, "shape"):  # a NumPy array or scalar: SI already
        return value if value.shape else float(value)
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    raise error(f"expected a quantity in {unit or 'no unit'}, got {type(value).__name__} {value!r}",
                key=name, hint=f"pass {ACCEPTS}")


def to_angle(
    value: object,
    *,
    key: str | None = None,
    low_deg: float = 0.0,
    high_deg: float = 180.0,
    error=ManifestError,
) -> float:
    """An angle in radians from a quantity with an angle unit (``"20 deg"``, ``"0.35 rad"``) or a
    bare number of **degrees**, checked to lie in ``[low_deg, high_deg]`` degrees.

    A bare number is degrees because that is how people write contact and immersion angles; the one
    rule for both command lines.

    >>> round(to_angle("120"), 6), round(to_angle("0.5 rad"), 6)
    (2.094395, 0.5)

    Raises
    ------
    error
        Naming ``key``, for a value that is not an angle or lies outside the range.
    """
    import math

    degrees = to_si(value, "deg", key=key, require_unit=False, example='"20 deg"', error=error)
    if not low_deg <= degrees <= high_deg:
        raise error(f"{value!r} is outside {low_deg:g} to {high_deg:g} degrees", key=key,
                    hint='a bare number is degrees; e.g. "20 deg" or "0.35 rad"')
    return math.radians(degrees)


def format_si(value: float, unit: str, display_unit: str, digits: int = 4) -> str:
    """Format an SI value in ``display_unit`` for people, e.g. ``format_si(3.56e-6, "N", "uN")``."""
    q = registry().Quantity(value, unit).to(display_unit)
    return f"{q.magnitude:.{digits}g} {display_unit}"
