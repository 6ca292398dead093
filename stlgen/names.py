"""Names: every place an agent id or a problem name becomes a file name, a C identifier, a macro, an include guard
or an npz key goes through this module, so that two different ids never end up under one name.

Two spellings:

- :func:`key_part` / :func:`decode_key_part`: a *reversible* escaping for the keys of ``trajectory.npz`` (and the
  per-agent CSV columns). Ids made of ASCII letters and digits are kept as they are (``x_1``, ``xhat_2_4`` stay);
  every other character becomes ``-<hex code point>-``. The result never contains ``_``, ``/``, ``.`` or a
  space, so ``xhat_<i>_<r>`` splits back into its two ids without ambiguity (ids ``p_q``/``r`` and ``p``/``q_r``
  give ``xhat_p-5f-q_r`` and ``xhat_p_q-5f-r``) and no key can name a path.
- :func:`c_names`: one C identifier fragment per agent, used for ``agent_<c>.c/.h``, the function prefix
  ``<problem>_agent_<c>``, its macros and its include guard. :func:`c_identifier` keeps letters and digits and
  escapes the rest (lossy: ``a b`` and ``a_x20_b`` meet); the fragments are then made unique *under case folding*
  (macros are upper case, and ``agent_a.h``/``agent_A.h`` collide on a case-insensitive file system) and no longer
  than :data:`MAX_C_NAME`. Resolution is deterministic: a fragment that is unique and short keeps its spelling;
  the others, in agent order, get ``_<k>`` with the smallest k >= 2 that is free (long ones are cut and carry
  8 hex digits of the id's SHA-256 first). The table id -> fragment is stored in ``manifest.json``.
"""
from __future__ import annotations

import hashlib
import re
from typing import Iterable, Mapping, Sequence

__all__ = ["C_KEYWORDS", "MAX_C_NAME", "c_identifier", "c_names", "decode_key_part", "key_part", "npz_key",
           "problem_c_name", "split_npz_key"]

C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto if inline int long "
    "register restrict return short signed sizeof static struct switch typedef union unsigned void volatile while "
    "_Bool _Complex _Imaginary main".split()
)

#: longest C name fragment for an agent or a problem (file names stay far below 255 bytes)
MAX_C_NAME = 48

_ALNUM = re.compile(r"[A-Za-z0-9]+")
_ESCAPED = re.compile(r"-([0-9a-f]+)-")


def c_identifier(text: str, *, standalone: bool = True) -> str:
    """A safe C identifier for ``text``: ASCII letters and digits kept, anything else escaped as xHH between
    single underscores (runs of underscores folded, none at either end, as CasADi requires of function names).

    ``standalone`` names (not preceded by a prefix) that start with a digit get an ``n`` in front; C keywords
    get a ``kw_`` in front. Two texts can map to the same identifier (``a b`` and ``a_x20_b``): :func:`c_names`
    resolves that.
    """
    out = []
    for ch in str(text):
        if ch.isascii() and ch.isalnum():
            out.append(ch)
        elif ch == "_":
            out.append("_")
        else:
            out.append(f"_x{ord(ch):x}_")
    s = re.sub(r"_+", "_", "".join(out)).strip("_") or "n"
    if standalone and s[0].isdigit():
        s = "n" + s
    if s in C_KEYWORDS:
        s = "kw_" + s
    return s


def _digest(text: str) -> str:
    return hashlib.sha256(str(text).encode("utf-8", "surrogatepass")).hexdigest()[:8]


def _shorten(base: str, original: str, limit: int) -> str:
    if len(base) <= limit:
        return base
    return base[: limit - 9].rstrip("_") + "_" + _digest(original)


def problem_c_name(name: str) -> str:
    """The problem's C name (file stem ``<c>_sim``, function prefix, macro prefix), at most :data:`MAX_C_NAME`."""
    return _shorten(c_identifier(name), name, MAX_C_NAME)


def c_names(ids: Sequence[str], *, reserved: Iterable[str] = ()) -> dict[str, str]:
    """One C name fragment per id: valid after a prefix, unique under case folding (and distinct from the
    case-folded ``reserved`` ones), at most :data:`MAX_C_NAME` characters; deterministic (see the module text)."""
    bases = {a: _shorten(c_identifier(a, standalone=False), a, MAX_C_NAME) for a in ids}
    counts: dict[str, int] = {}
    for b in bases.values():
        counts[b.casefold()] = counts.get(b.casefold(), 0) + 1
    taken = {r.casefold() for r in reserved}
    out: dict[str, str] = {}
    for a in ids:  # pass 1: unique fragments keep their spelling
        b = bases[a]
        if counts[b.casefold()] == 1 and b.casefold() not in taken:
            out[a] = b
    taken |= {v.casefold() for v in out.values()}
    for a in ids:  # pass 2: the rest, in id order, take the first free suffix
        if a in out:
            continue
        b, k = bases[a], 2
        while True:
            cand = f"{_shorten(b, a, MAX_C_NAME - len(str(k)) - 1)}_{k}"
            if cand.casefold() not in taken:
                break
            k += 1
        out[a] = cand
        taken.add(cand.casefold())
    return out


def key_part(agent_id: str) -> str:
    """The reversible spelling of an id inside an npz key or CSV column: letters and digits kept, any other
    character as ``-<hex>-``."""
    text = str(agent_id)
    if _ALNUM.fullmatch(text):
        return text
    return "".join(ch if ch.isascii() and ch.isalnum() else f"-{ord(ch):x}-" for ch in text)


def decode_key_part(part: str) -> str:
    """The id :func:`key_part` spelled as ``part``; ValueError if ``part`` is not such a spelling."""
    out, pos = [], 0
    for m in _ESCAPED.finditer(part):
        plain = part[pos:m.start()]
        if not (plain == "" or _ALNUM.fullmatch(plain)):
            raise ValueError(f"{part!r} is not an escaped id")
        out.append(plain)
        out.append(chr(int(m.group(1), 16)))
        pos = m.end()
    rest = part[pos:]
    if rest and not _ALNUM.fullmatch(rest):
        raise ValueError(f"{part!r} is not an escaped id")
    out.append(rest)
    text = "".join(out)
    if not text or key_part(text) != part:
        raise ValueError(f"{part!r} is not an escaped id")
    return text


def npz_key(kind: str, *ids: str) -> str:
    """``kind_<id>[_<id>]`` with each id escaped by :func:`key_part` (``npz_key("xhat", "2", "4") == "xhat_2_4"``)."""
    return "_".join([kind, *(key_part(i) for i in ids)])


def split_npz_key(key: str, kinds: Mapping[str, int]) -> tuple[str, tuple[str, ...]]:
    """The inverse of :func:`npz_key`: ``kinds`` maps each kind to its number of ids; the longest matching kind
    wins (``robustness_true_2`` is kind ``robustness_true``, not ``robustness``)."""
    for kind in sorted(kinds, key=len, reverse=True):
        if key == kind and kinds[kind] == 0:
            return kind, ()
        if key.startswith(kind + "_") and kinds[kind] > 0:
            parts = key[len(kind) + 1:].split("_")
            if len(parts) == kinds[kind]:
                try:
                    return kind, tuple(decode_key_part(p) for p in parts)
                except ValueError:
                    continue
    raise ValueError(f"{key!r} is not a key of the given kinds")


def shortened(text: str, limit: int) -> str:
    """``text`` cut to ``limit`` characters (an ellipsis at the end), for the one-line error messages."""
    return text if len(text) <= limit else text[: limit - 3] + "..."


def symbol_fragment(text: str) -> str:
    """An id as part of a CasADi symbol or function name (``x_<id>``, ``w_<id>``): letters, digits and ``_``. Not a
    C identifier of the generated code (:func:`c_names` makes those, unique and length-limited)."""
    return re.sub(r"[^A-Za-z0-9]+", "_", text).strip("_") or "agent"

