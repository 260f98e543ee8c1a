"""Print the symbolic model as CasADi code and write the files of ``generated/``.

Each block of ``generated/expressions.py`` is one set of sympy expressions with
common subexpressions eliminated, printed as straight-line Python over CasADi
types.  ``generated/table.py`` (from ``derive/templates/table.py``) holds Table I
and the vectors' names without CasADi.  ``generated/fivebar.py`` (from ``derive/templates/fivebar.py``) composes
the blocks into CasADi functions: the 2x2 linear solves for J, dJ/dt and the
accelerations are done there numerically, never as a symbolic inverse.
"""

import hashlib
import json
import pathlib
from importlib import metadata

import sympy as sp
from sympy.printing.pycode import PythonCodePrinter

from derive import closed_loop as ctl
from derive import control_laws as laws
from derive import dynamics as dyn
from derive import kinematics as kin
from derive.parameters import DESCRIPTIONS, PAPER, PARAMETERS, SYMBOLS, UNITS, coulomb_smoothing

ROOT = pathlib.Path(__file__).resolve().parent.parent
DERIVE_DIR = ROOT / "derive"
GENERATED_DIR = ROOT / "generated"
TEMPLATE = DERIVE_DIR / "templates" / "fivebar.py"
TABLE_TEMPLATE = DERIVE_DIR / "templates" / "table.py"
TABLE_PLACEHOLDER = "TABLE_I = None  # filled in by derive.codegen"
HEADER = "# Written by `make derive` from derive/; do not edit by hand.\n"


class CasadiPrinter(PythonCodePrinter):
    """Python code printer whose functions are CasADi's (imported unqualified)."""

    def __init__(self):
        super().__init__({"fully_qualified_modules": False})

    def _print_Function(self, expr):
        if expr.func.__name__ == "coulomb_sign":
            return "_coulomb_sign(%s)" % ", ".join(self._print(a) for a in expr.args)
        if expr.func.__name__ == "saturation":
            return "_saturation(%s)" % self._print(expr.args[0])
        return super()._print_Function(expr)


def _unpack_lines(name, symbols, used):
    lines = []
    for index, symbol in enumerate(symbols):
        if symbol in used:
            lines.append(f"    {symbol} = {name}[{index}]")
    return lines


def _format_output(printer, matrix):
    if matrix.shape[1] == 1:
        return "vertcat(%s)" % ", ".join(printer.doprint(e) for e in matrix)
    rows = ", ".join("[%s]" % ", ".join(printer.doprint(e) for e in matrix.row(r))
                     for r in range(matrix.shape[0]))
    return f"blockcat([{rows}])"


def emit_block(name, doc, arguments, outputs):
    """Print one block as a Python function.

    Parameters
    ----------
    name : str
        Function name.
    doc : str
        One-line docstring.
    arguments : list of (str, sequence of sympy.Symbol)
        Argument names, each a vector whose entries are the given symbols.
    outputs : list of sympy.Matrix
        Returned, in order, as CasADi column vectors or matrices.

    Returns
    -------
    str
        The source of the function.
    """
    printer = CasadiPrinter()
    flat = [e for m in outputs for e in m]
    replacements, reduced = sp.cse(flat, symbols=sp.numbered_symbols("x"), order="canonical")
    used = set()
    for e in flat:
        used |= e.free_symbols
    known = set()
    for _, symbols in arguments:
        known |= set(symbols)
    missing = used - known - {s for s, _ in replacements}
    if missing:
        raise ValueError(f"block {name}: free symbols without an argument: {sorted(map(str, missing))}")
    lines = [f"def {name}({', '.join(arg for arg, _ in arguments)}):", f'    """{doc}"""']
    for arg, symbols in arguments:
        lines += _unpack_lines(arg, symbols, used)
    for symbol, expr in replacements:
        lines.append(f"    {symbol} = {printer.doprint(expr)}")
    results, start = [], 0
    for m in outputs:
        size = m.shape[0] * m.shape[1]
        results.append(_format_output(printer, sp.Matrix(m.shape[0], m.shape[1], reduced[start:start + size])))
        start += size
    lines.append("    return " + (results[0] if len(results) == 1 else "(" + ", ".join(results) + ")"))
    return "\n".join(lines) + "\n"


def blocks():
    """The blocks of ``generated/expressions.py``: (name, doc, arguments, outputs).

    Blocks of the dynamics take cos and sin of the joint angles (``cq``, ``sq``)
    rather than the angles: the passive ones come from P algebraically, which
    keeps atan2, sin and cos out of the integrators' right-hand side.
    """
    params = list(SYMBOLS.values())
    trig = kin.in_trig_symbols
    cq, sq = list(kin.cos_q), list(kin.sin_q)
    q, dq, qa, dqa, xy = list(kin.q), list(kin.dq), list(kin.qa), list(kin.dqa), list(kin.xy)
    qp_fk, xy_fk = kin.forward_kinematics()
    cos_p, sin_p, xy_trig = kin.forward_kinematics_trig()
    qa_ik, cos_ik = kin.inverse_kinematics()
    hp, ha = kin.constraint_jacobians()
    dhp, dha = kin.constraint_jacobian_rates()
    mass, coriolis = dyn.coupled_dynamics()
    mass_t, coriolis_t = dyn.reduced_dynamics()
    gravity, gravity_t = dyn.coupled_gravity(), dyn.reduced_gravity()
    in_trig = [("cq", cq), ("sq", sq)]
    return [
        ("forward_kinematics", "Absolute passive angles and P from the active angles (assembly mode of docs/model.md).",
         [("qa", qa), ("p", params)], [qp_fk, xy_fk]),
        ("forward_kinematics_trig", "cos and sin of the passive angles, and P, from cos and sin of the active ones.",
         [("cqa", cq[:2]), ("sqa", sq[:2]), ("p", params)], [cos_p, sin_p, xy_trig]),
        ("inverse_kinematics", "Active angles of P (working mode of docs/model.md), cosines c_i of their arc-cosines.",
         [("xy", xy), ("p", params)], [qa_ik, cos_ik]),
        ("loop_closure", "Loop-closure residual h(theta) of Eq. 10.",
         [("q", q), ("p", params)], [kin.loop_closure()]),
        ("constraint_jacobians", "dh/dtheta_p and dh/dtheta_a.",
         in_trig + [("p", params)], [hp.applyfunc(trig), ha.applyfunc(trig)]),
        ("constraint_jacobian_rates", "Time derivatives of dh/dtheta_p and dh/dtheta_a.",
         in_trig + [("dq", dq), ("p", params)], [dhp.applyfunc(trig), dha.applyfunc(trig)]),
        ("singularity_measures", "sin(qp1 - qp2), sin(qa1 - qp1), sin(qp2 - qa2): positive in the working mode.",
         in_trig, [kin.singularity_measures().applyfunc(trig)]),
        ("coupled_dynamics", "The 4x4 M and C of Eq. 7, order (qa1, qa2, qp1, qp2), payload in chain 1's block.",
         in_trig + [("dq", dq), ("p", params)], [mass.applyfunc(trig), coriolis.applyfunc(trig)]),
        ("coupled_gravity", "The 4-vector G = dV/dtheta, order (qa1, qa2, qp1, qp2), payload on chain 1.",
         in_trig + [("p", params)], [gravity.applyfunc(trig)]),
        ("reduced_gravity", "G_t = Psi^T G (Eq. 14 extended) for a given J.",
         in_trig + [("jac", list(dyn.J)), ("p", params)], [gravity_t.applyfunc(trig)]),
        ("reduced_dynamics", "M_t and C_t of Eq. 14 for given J and dJ/dt (dq holds dqp = J dqa).",
         in_trig + [("dq", dq), ("jac", list(dyn.J)), ("jac_rate", list(dyn.dJ)), ("p", params)],
         [mass_t.applyfunc(trig), coriolis_t.applyfunc(trig)]),
        ("constraint_bias", "(d/dt dh/dtheta) theta': gamma = -(dh/dtheta_p)^-1 times this.",
         in_trig + [("dq", dq), ("p", params)], [kin.constraint_bias().applyfunc(trig)]),
        ("payload_chain_constants", "Chain 1's gamma of Eq. 6 with the payload, and m_payload l1_1^2.",
         [("p", params)], [dyn.payload_chain_constants()]),
        ("reduced_mass", "M_t = Psi^T M Psi (Eq. 14) for a given J and chain 1's constants.",
         in_trig + [("jac", list(dyn.J)), ("coupling", list(dyn.coupling)), ("p", params)],
         [dyn.reduced_mass(coupling_symbol=True).applyfunc(trig)]),
        ("reduced_bias_terms", "C_t dqa + G_t = Psi^T (M [0; gamma] + C dq + G), gamma = (dJ/dt) dqa.",
         in_trig + [("dq", dq), ("jac", list(dyn.J)), ("gamma", list(dyn.gamma)), ("coupling", list(dyn.coupling)),
                    ("p", params)],
         [dyn.reduced_bias_terms(coupling_symbol=True).applyfunc(trig)]),
        ("active_friction", "f_a of Eq. 8 with the Coulomb sign smoothed as tanh(v / eps).",
         [("dqa", dqa), ("p", params), ("eps", [coulomb_smoothing])], [dyn.active_friction()]),
        ("control_torque", "Computed torque + PID (Eqs. 15-17) from the model's M_t, C_t, G_t and f_a.",
         [("mass_model", list(ctl.mass_model)), ("coriolis_model", list(ctl.coriolis_model)),
          ("gravity_model", list(ctl.gravity_model)),
          ("friction_model", list(ctl.friction_model)), ("e", list(ctl.error)),
          ("de", list(ctl.error_rate)), ("ie", list(ctl.error_integral)),
          ("ddqd", list(ctl.reference_acceleration)), ("dqa", list(ctl.velocity)),
          ("gains", [ctl.k_p, ctl.k_d, ctl.k_i, ctl.feedforward])],
         [ctl.control_torque()]),
        ("pid_gains", "k_P, k_D, k_I from xi and omega_r (poles of (s + w)(s^2 + 2 xi w s + w^2)).",
         [("omega_r", [ctl.omega_r]), ("xi", [ctl.xi])], [sp.Matrix(ctl.pid_gains())]),
    ] + law_blocks()


def law_blocks():
    """The blocks of the control laws past computed torque (``derive.control_laws``)."""
    trig = kin.in_trig_symbols
    cq, sq = list(kin.cos_q), list(kin.sin_q)
    params = list(SYMBOLS.values())
    errors = [("e", list(ctl.error)), ("de", list(ctl.error_rate)), ("ie", list(ctl.error_integral))]
    gains = [("gains", [ctl.k_p, ctl.k_d, ctl.k_i])]
    passivity = [("mass_model", list(ctl.mass_model)), ("christoffel", list(laws.christoffel)),
                 ("gravity_model", list(ctl.gravity_model)), ("friction_model", list(ctl.friction_model)),
                 ("e", list(ctl.error)), ("de", list(ctl.error_rate)), ("ddqd", list(ctl.reference_acceleration)),
                 ("passivity_gains", [laws.slope, laws.damping])]
    return [
        ("reduced_velocity_terms", "Q = C_t dqa = Psi^T (M [0; gamma] + C dq), gamma = (dJ/dt) dqa.",
         [("cq", cq), ("sq", sq), ("dq", list(kin.dq)), ("jac", list(dyn.J)), ("gamma", list(dyn.gamma)),
          ("coupling", list(dyn.coupling)), ("p", params)],
         [dyn.reduced_velocity_terms(coupling_symbol=True).applyfunc(trig)]),
        ("feedforward_torque", "The model's inverse dynamics along the reference with the PID scaled by M^(theta_d).",
         [("mass_reference", list(laws.mass_reference)), ("bias_reference", list(laws.bias_reference)),
          ("friction_reference", list(laws.friction_reference))] + errors
         + [("ddqd", list(ctl.reference_acceleration))] + gains,
         [laws.feedforward_torque()]),
        ("pid_torque", "Decentralised joint PID D (K_P e + K_D e' + K_I z) + G^ + f^.",
         [("joint_inertia", list(laws.joint_inertia)), ("gravity_model", list(ctl.gravity_model)),
          ("friction_model", list(ctl.friction_model))] + errors + gains,
         [laws.pid_torque()]),
        ("passivity_reference", "theta_r' = theta_d' + lambda e and s = e' + lambda e (Slotine-Li).",
         [("dqd", list(laws.reference_velocity)), ("e", list(ctl.error)), ("de", list(ctl.error_rate)),
          ("slope", [laws.slope])],
         list(laws.passivity_reference())),
        ("christoffel_product", "C^(theta, theta') theta_r' from Q(theta' + theta_r') and Q(theta' - theta_r').",
         [("q_sum", list(laws.velocity_terms_sum)), ("q_difference", list(laws.velocity_terms_difference))],
         [laws.christoffel_product()]),
        ("passivity_torque", "Slotine-Li: M^ theta_r'' + C^ theta_r' + G^ + f^ + K M^ s.",
         passivity, [laws.passivity_torque()]),
        ("sliding_mode_torque", "Slotine-Li plus k_s sat(s / phi) per joint.",
         passivity + [("switching", list(laws.switching_gain) + [laws.boundary_layer])],
         [laws.sliding_mode_torque()]),
    ]


EXPRESSIONS_PRELUDE = '''"""CSE'd expressions of the five-bar model, printed from derive/ by sympy."""

from casadi import (acos, atan2, blockcat, cos, fmax, fmin, if_else, sign, sin,  # noqa: F401
                    sqrt, tanh, vertcat)


def _coulomb_sign(velocity, eps):
    """tanh(velocity / eps) for eps > 0, sign(velocity) for eps = 0."""
    return if_else(eps > 0, tanh(velocity / fmax(eps, 1e-300)), sign(velocity))


def _saturation(value):
    """value clipped to [-1, 1]."""
    return fmin(fmax(value, -1), 1)
'''


def expressions_source():
    """The source of ``generated/expressions.py``."""
    parts = [HEADER + EXPRESSIONS_PRELUDE]
    for name, doc, arguments, outputs in blocks():
        parts.append("\n\n" + emit_block(name, doc, arguments, outputs))
    return "".join(parts)


def _table_literal():
    rows = []
    for name in PARAMETERS:
        rows.append(f"    ({name!r}, {PAPER[name]!r}, {UNITS[name]!r}, {DESCRIPTIONS[name]!r}),")
    return "(\n" + "\n".join(rows) + "\n)"


def fivebar_source():
    """The source of ``generated/fivebar.py``: the template as it is."""
    return HEADER + TEMPLATE.read_text()


def table_source():
    """The source of ``generated/table.py``: the template with Table I filled in."""
    return HEADER + TABLE_TEMPLATE.read_text().replace(TABLE_PLACEHOLDER, "TABLE_I = " + _table_literal())


def source_hash():
    """SHA-256 over derive/'s sources (paths and contents), in sorted order."""
    digest = hashlib.sha256()
    for path in sorted(DERIVE_DIR.rglob("*.py")):
        if "__pycache__" in path.parts:
            continue
        digest.update(path.relative_to(ROOT).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def manifest():
    """The manifest: what generated/ was written from."""
    return {
        "derive_sha256": source_hash(),
        "sympy": metadata.version("sympy"),
        "casadi": metadata.version("casadi"),
        "files": ["__init__.py", "expressions.py", "fivebar.py", "table.py"],
    }


def generated_files():
    """Mapping file name -> text of every file of generated/."""
    return {
        "__init__.py": HEADER + '"""Code generated from derive/ by `make derive`."""\n',
        "expressions.py": expressions_source(),
        "fivebar.py": fivebar_source(),
        "table.py": table_source(),
        "manifest.json": json.dumps(manifest(), indent=2, sort_keys=True) + "\n",
    }


def write(directory=GENERATED_DIR):
    """Write generated/; return the names of the files whose content changed."""
    directory = pathlib.Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    changed = []
    for name, text in generated_files().items():
        path = directory / name
        if not path.exists() or path.read_text() != text:
            path.write_text(text)
            changed.append(name)
    return changed
