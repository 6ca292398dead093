"""The C of the CasADi kernels (one per agent structure and phase): CasADi's CodeGenerator with static_aux and cse,
wrapped by templates/kernel.*.j2, and the facts the targets read from it (signature, work size)."""
from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass

import casadi as ca
import jinja2

from stlgen.codegen.c_text import (
    REAL_TYPES,
    c_comment,
    to_single,
)
from stlgen.codegen.libm import LIBM_HEADER
from stlgen.laws.kernel import Kernel
from stlgen.laws.kernels import SystemLaws


# ----------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class KernelCode:
    kernel: Kernel
    symbol: str
    file_stem: str
    users: tuple[str, ...]
    work: int = 0   # reals of work memory the generated body really uses (0: none, the caller passes NULL)


_CASADI_FN = re.compile(
    r"(static int casadi_f\d+\(const casadi_real\*\* arg, casadi_real\*\* res, casadi_int\* iw, "
    r"casadi_real\* w, int mem\) \{\n)")


_RELEASE = re.compile(r"(void \w+_release\(int mem\) \{\n)")


def _kernel_source(kc: KernelCode, precision: str = "double", cname: str | None = None) -> str:
    f = kc.kernel.function
    sx_in = [ca.SX.sym(f.name_in(k), f.sparsity_in(k)) for k in range(f.n_in())]
    renamed = ca.Function(kc.symbol, sx_in, f.call(sx_in), f.name_in(), f.name_out(), {"cse": True})
    gen = ca.CodeGenerator(f"{kc.file_stem}.c", {
        "prefix": f"{kc.symbol}_", "static_aux": True, "with_header": False,
        "casadi_real": REAL_TYPES[precision], "casadi_int": "int"})
    gen.add(renamed)
    text = gen.dump()
    # CasADi's bodies ignore some of the standard arguments; say so, so -Wextra -Werror accepts the file.
    text = _CASADI_FN.sub(r"\1  (void)arg; (void)res; (void)iw; (void)w; (void)mem;\n", text)
    text = _RELEASE.sub(r"\1  (void)mem;\n", text)
    # the strict profile's elementary functions (stlgen.codegen.libm): after <math.h>, which they replace
    text = text.replace("#include <math.h>\n", f'#include <math.h>\n#include "{LIBM_HEADER}"\n', 1)
    if cname is not None:
        text = _own_types(text, kc.file_stem, cname)
    return to_single(text) if precision == "single" else text


_CASADI_TYPES = ("#ifndef casadi_real\n#define casadi_real {real}\n#endif\n\n"
                 "#ifndef casadi_int\n#define casadi_int int\n#endif\n")
_EXPORTED = re.compile(r"^CASADI_SYMBOL_EXPORT ([^(\n]*?\b\w+)\(([^)]*)\) \{", re.M)


def _own_types(text: str, stem: str, cname: str) -> str:
    """The kernel file with CasADi's ``casadi_real``/``casadi_int`` macros bound to the project's own types
    (``<name>_real``, ``<name>_int``, declared in its header) for this file only, after its own header: no header
    defines a ``casadi_*`` macro, so another CasADi header cannot change the types."""
    for real in REAL_TYPES.values():
        block = _CASADI_TYPES.format(real=real)
        if block in text:
            return text.replace(block, f'#include "{stem}.h"\n\n/* CasADi\'s type names, in this file only: the '
                                       f'project\'s own types */\n#undef casadi_real\n#define casadi_real '
                                       f'{cname}_real\n#undef casadi_int\n#define casadi_int {cname}_int\n')
    raise AssertionError(f"{stem}: CasADi's type definitions not found")


def exported_prototypes(text: str, cname: str) -> list[str]:
    """The prototypes of every function a CasADi kernel file exports, in the project's types (for its header, so
    the file is -Wmissing-prototypes clean)."""
    out = []
    for head, args in _EXPORTED.findall(text):
        out.append(re.sub(r"\bcasadi_(real|int)\b", rf"{cname}_\1", f"{head}({args});"))
    return out


def uses_work(body: str) -> bool:
    """Whether a CasADi kernel body reads or writes its real work array ``w`` (SX bodies keep temporaries in
    locals, so the size CasADi reports, ``sz_w``, is not what the caller must provide)."""
    code = body.replace("(void)w;", "")
    code = code[code.index("static int casadi_f"):] if "static int casadi_f" in code else code
    code = code.split("CASADI_SYMBOL_EXPORT int", 1)[0]
    return re.search(r"(?<![\w.])w(?:\[|\s*\+|\s*,)", code.split("{", 1)[1]) is not None


def _signature(f: ca.Function) -> str:
    ins = ", ".join(f"{f.name_in(k)}[{f.nnz_in(k)}]" for k in range(f.n_in()))
    outs = ", ".join(f"{f.name_out(k)}[{f.nnz_out(k)}]" for k in range(f.n_out()))
    return f"({ins}) -> ({outs})"


def _kernel_codes(laws: SystemLaws, cname: str) -> dict[str, KernelCode]:
    """One :class:`KernelCode` per distinct kernel (structure), named by its first-use index, with its users."""
    users: dict[str, list[str]] = {}
    for al in laws.agents:
        for k in (al.observer, al.task, al.input, al.plant):
            if k is not None:
                users.setdefault(k.key + k.kind, []).append(al.agent)
    kcodes: dict[str, KernelCode] = {}
    for idx, k in enumerate(laws.kernels):
        stem = f"kernel_{idx}_{k.kind}"
        kcodes[k.key + k.kind] = KernelCode(k, f"{cname}_k{idx}_{k.kind}", stem, tuple(users[k.key + k.kind]))
    return kcodes


def _render_kernel(env: jinja2.Environment, pre: str, kc: KernelCode, files: dict[str, str],
                   precision: str, cname: str) -> KernelCode:
    """kernel_<k>_<kind>.c/.h of one kernel into ``files``; returns ``kc`` with the work memory its body uses."""
    f = kc.kernel.function
    body = _kernel_source(kc, precision, cname)
    ctx = {
        "preamble": pre,
        "guard": f"{kc.symbol.upper()}_H",
        "kernel": {
            "symbol": kc.symbol, "macro": kc.symbol.upper(), "kind": kc.kernel.kind,
            "users": [c_comment(u) for u in kc.users], "signature": _signature(f),
            "n_in": f.n_in(), "n_out": f.n_out(), "sz_iw": f.sz_iw(), "sz_w": f.sz_w(),
            "real": REAL_TYPES[precision], "types": cname, "types_macro": cname.upper(),
            "exported": [p for p in exported_prototypes(body, cname) if not p.startswith(f"int {kc.symbol}(")],
        },
        "body": body,
    }
    files[f"{kc.file_stem}.h"] = env.get_template("kernel.h.j2").render(**ctx)
    files[f"{kc.file_stem}.c"] = env.get_template("kernel.c.j2").render(**ctx)
    return dataclasses.replace(kc, work=f.sz_w() if uses_work(body) else 0)
