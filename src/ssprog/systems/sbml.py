"""Systems read from SBML (``.xml`` / ``.sbml``) or Antimony (``.ant``) files.

`SBMLSystem` translates the model's kinetic laws, assignment rules and rate rules (libsbml's
AST) into one vectorised numpy function, so ``rhs(x, u)`` runs over whole batches as the
built-in systems do (RK4 data, true steady states, Jacobians, multistart). The inputs are
global parameters or boundary species held constant (the inducers); the states are floating
species (concentrations; amounts for ``hasOnlySubstanceUnits`` species). ``integrator="cvode"``
simulates with libroadrunner instead (events and rules exactly as roadrunner treats them).
Conservation laws are the nonnegative elementary rows of the stoichiometry's left null space.
See ``docs/sbml.md``.
"""

from __future__ import annotations

import graphlib
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np
from scipy.linalg import null_space
from scipy.optimize import linprog

from ssprog.systems.base import System

log = logging.getLogger(__name__)

#: ``system.input_scale`` choices: how the data generators draw input values in the box
INPUT_SCALES = ("linear", "log")
#: CVODE tolerances of the ``cvode`` path (relative, absolute); measured: benchmarks/README.md
CVODE_RTOL = 1e-10
CVODE_ATOL = 1e-12
SUFFIXES = (".xml", ".sbml", ".ant")


class SBMLError(ValueError):
    """A model file that cannot be used; the message names ``system.path`` and the file."""


def read_sbml_text(path: str | Path) -> str:
    """The SBML text of ``path``: an SBML file as it is, an Antimony file converted."""
    path = Path(path)
    where = f"system.path: {path}"
    if path.suffix.lower() not in SUFFIXES:
        raise SBMLError(
            f"{where}: unknown model format '{path.suffix}' (use {', '.join(SUFFIXES)})"
        )
    if not path.is_file():
        raise SBMLError(f"{where}: no such model file")
    text = path.read_text(errors="replace")
    if path.suffix.lower() != ".ant":
        return text
    return antimony_to_sbml(text, where)


def antimony_to_sbml(text: str, where: str = "antimony") -> str:
    """SBML (level 3) of the main module of an Antimony model ``text``."""
    import antimony

    antimony.clearPreviousLoads()
    if antimony.loadAntimonyString(text) < 0:
        error = " ".join(antimony.getLastError().split())
        raise SBMLError(f"{where}: not a valid Antimony model ({error})")
    return antimony.getSBMLString(antimony.getMainModuleName())


def _document(text: str, where: str):
    """The libsbml document of ``text``; errors (not warnings) raise `SBMLError`."""
    import libsbml

    doc = libsbml.readSBMLFromString(text)
    for i in range(doc.getNumErrors()):
        err = doc.getError(i)
        if err.getSeverity() >= libsbml.LIBSBML_SEV_ERROR:
            msg = " ".join(err.getMessage().split())
            raise SBMLError(f"{where}: not a valid SBML file (line {err.getLine()}: {msg})")
    if doc.getModel() is None:
        raise SBMLError(f"{where}: not a valid SBML file (no model)")
    return doc


class _Translator:
    """libsbml ASTs as numpy expressions; ``names`` maps an SBML id to its Python name."""

    def __init__(self, names: Mapping[str, str], where: str) -> None:
        import libsbml

        self.names, self.where, self.sb = names, where, libsbml
        s = libsbml
        self.binary = {s.AST_PLUS: "+", s.AST_TIMES: "*"}
        self.relational = {
            s.AST_RELATIONAL_EQ: "==", s.AST_RELATIONAL_NEQ: "!=", s.AST_RELATIONAL_LT: "<",
            s.AST_RELATIONAL_LEQ: "<=", s.AST_RELATIONAL_GT: ">", s.AST_RELATIONAL_GEQ: ">=",
        }  # fmt: skip
        self.logical = {
            s.AST_LOGICAL_AND: "np.logical_and.reduce",
            s.AST_LOGICAL_OR: "np.logical_or.reduce",
            s.AST_LOGICAL_XOR: "np.logical_xor.reduce",
        }
        self.unary = {
            s.AST_FUNCTION_ABS: "np.abs", s.AST_FUNCTION_EXP: "np.exp",
            s.AST_FUNCTION_LN: "np.log", s.AST_FUNCTION_FLOOR: "np.floor",
            s.AST_FUNCTION_CEILING: "np.ceil", s.AST_FUNCTION_SIN: "np.sin",
            s.AST_FUNCTION_COS: "np.cos", s.AST_FUNCTION_TAN: "np.tan",
            s.AST_FUNCTION_ARCSIN: "np.arcsin", s.AST_FUNCTION_ARCCOS: "np.arccos",
            s.AST_FUNCTION_ARCTAN: "np.arctan", s.AST_FUNCTION_SINH: "np.sinh",
            s.AST_FUNCTION_COSH: "np.cosh", s.AST_FUNCTION_TANH: "np.tanh",
            s.AST_LOGICAL_NOT: "np.logical_not", s.AST_FUNCTION_FACTORIAL: "_factorial",
        }  # fmt: skip
        self.reduce = {s.AST_FUNCTION_MAX: "np.maximum", s.AST_FUNCTION_MIN: "np.minimum"}
        self.constants = {
            s.AST_CONSTANT_PI: repr(math.pi), s.AST_CONSTANT_E: repr(math.e),
            s.AST_CONSTANT_TRUE: "True", s.AST_CONSTANT_FALSE: "False",
            s.AST_NAME_AVOGADRO: "6.02214076e23",
        }  # fmt: skip

    def __call__(self, ast, local: Mapping[str, str] | None = None) -> str:
        """The Python expression of ``ast``; ``local``: names bound first (lambda arguments,
        a kinetic law's local parameters)."""
        if ast is None:
            raise SBMLError(f"{self.where}: a math element is missing")
        return self._expr(ast, local or {})

    def _expr(self, a, local: Mapping[str, str]) -> str:
        s, t = self.sb, a.getType()
        kids = [self._expr(a.getChild(i), local) for i in range(a.getNumChildren())]
        if t in (s.AST_INTEGER, s.AST_REAL, s.AST_REAL_E, s.AST_RATIONAL):
            return f"({float(a.getValue())!r})"
        if t in self.constants:
            return self.constants[t]
        if t == s.AST_NAME:
            name = a.getName()
            if name in local:
                return local[name]
            if name not in self.names:
                raise SBMLError(f"{self.where}: unknown identifier '{name}' in a formula")
            return self.names[name]
        if t == s.AST_NAME_TIME:
            raise SBMLError(f"{self.where}: uses time: only autonomous models are supported")
        if t in self.binary:
            neutral = "0.0" if t == s.AST_PLUS else "1.0"
            return "(" + f" {self.binary[t]} ".join(kids or [neutral]) + ")"
        if t == s.AST_MINUS:
            return f"(-{kids[0]})" if len(kids) == 1 else f"({kids[0]} - {kids[1]})"
        if t == s.AST_DIVIDE:
            return f"({kids[0]} / {kids[1]})"
        if t in (s.AST_POWER, s.AST_FUNCTION_POWER):
            return f"({kids[0]} ** {kids[1]})"
        if t == s.AST_FUNCTION_ROOT:
            return f"np.sqrt({kids[0]})" if len(kids) == 1 else f"({kids[1]} ** (1 / {kids[0]}))"
        if t == s.AST_FUNCTION_LOG:
            if len(kids) == 1:
                return f"np.log10({kids[0]})"
            return f"(np.log({kids[1]}) / np.log({kids[0]}))"
        if t in self.unary:
            return f"{self.unary[t]}({kids[0]})"
        if t in self.reduce:
            return f"{self.reduce[t]}.reduce(np.broadcast_arrays({', '.join(kids)}))"
        if t in self.logical:
            return f"{self.logical[t]}(np.broadcast_arrays({', '.join(kids)}))"
        if t in self.relational:
            if len(kids) != 2:
                raise SBMLError(f"{self.where}: a relation with {len(kids)} operands")
            return f"({kids[0]} {self.relational[t]} {kids[1]})"
        if t == s.AST_FUNCTION_PIECEWISE:
            out = kids[-1] if len(kids) % 2 else "np.nan"
            for value, cond in reversed(list(zip(kids[0::2], kids[1::2], strict=False))):
                out = f"np.where({cond}, {value}, {out})"
            return out
        if t == s.AST_FUNCTION:
            name = a.getName()
            if f"{name}()" not in self.names:
                raise SBMLError(f"{self.where}: unknown function '{name}'")
            return f"{self.names[f'{name}()']}({', '.join(kids)})"
        if t == s.AST_FUNCTION_REM:
            return f"np.fmod({kids[0]}, {kids[1]})"
        if t == s.AST_FUNCTION_QUOTIENT:
            return f"np.trunc({kids[0]} / {kids[1]})"
        what = a.getName() or s.formulaToL3String(a)
        raise SBMLError(f"{self.where}: unsupported math '{what}' (delay, csymbols, ...)")


def _factorial(x):
    """n! of the SBML ``factorial``, vectorised (the gamma function)."""
    from scipy.special import gamma

    return gamma(np.asarray(x, float) + 1)


def elementary_conservation_laws(S: np.ndarray, tol: float = 1e-9) -> np.ndarray | None:
    """Rows c with c @ S == 0 (S: states x reactions, already divided by volumes): the
    left null space as nonnegative elementary rows where it has such a basis (for each
    state, the nonnegative law of least total weight containing it, a linear program; an
    independent set kept, fewest species first), scaled to integers where they are; else
    scipy's orthonormal basis. None where nothing is conserved."""
    n = S.shape[0]
    basis = null_space(S.T, rcond=tol)
    k = basis.shape[1]
    if k == 0:
        return None
    found: list[np.ndarray] = []
    for i in range(n):
        pin = np.zeros((1, n))
        pin[0, i] = 1.0
        res = linprog(
            np.ones(n),
            A_eq=np.vstack([S.T, pin]),
            b_eq=np.r_[np.zeros(S.shape[1]), 1.0],
            bounds=(0, None),
            method="highs",
        )
        if res.status == 0:
            c = np.where(res.x > tol, res.x, 0.0)
            found.append(c / c[c > 0].min())
    found.sort(key=lambda c: (np.count_nonzero(c), int(np.flatnonzero(c)[0])))
    rows: list[np.ndarray] = []
    for c in found:
        if np.linalg.matrix_rank(np.array([*rows, c]), tol=1e-8) > len(rows):
            rows.append(c)
    if len(rows) < k:  # no nonnegative basis: the orthonormal one
        return basis.T.copy()
    C = np.array(rows)
    near = np.abs(C - np.round(C)) < 1e-9 * np.maximum(1.0, np.abs(C))
    C[near] = np.round(C[near])
    return C[np.argsort([int(np.flatnonzero(c)[0]) for c in C], kind="stable")]


class SBMLSystem(System):
    """A controlled ODE from an SBML / Antimony model file.

    ``inputs``: ids of global parameters or boundary species (held constant: the inducers);
    ``states``: floating species (default: all, in model order; a floating species left out
    is held at its initial value, as a boundary species); ``outputs``: ids reported by
    `output_values` (species, parameters, compartments, assignment-rule variables or
    reactions: their rates); ``params``: overrides of global parameters (defaults: the
    model's values); ``x0`` default: the model's initial concentrations;
    ``input_scale``: ``linear`` | ``log`` (the data generators draw inputs log-uniformly).
    ``integrator="cvode"``: data simulated by libroadrunner's CVODE (`simulate_cvode`); any
    other integrator, and every steady-state computation, uses the translated `rhs`.
    """

    name = "sbml"
    supports_cvode = True

    def __init__(
        self,
        path: str,
        inputs: Sequence[str],
        states: Sequence[str] | None = None,
        outputs: Sequence[str] | None = None,
        input_scale: str = "linear",
        x0: Sequence[float] | None = None,
        **system_keys,
    ) -> None:
        """``system_keys``: the `System` keys (params, input box, dt, max_step, ...)."""
        self.path = str(path)
        where = f"system.path: {self.path}"
        self._where = where
        text = read_sbml_text(self.path)
        doc = _document(text, where)
        model = doc.getModel()
        self.name = model.getId() or Path(self.path).stem
        self._check_supported(model, where, system_keys.get("integrator", "rk4"))
        species = {s.getId(): s for s in model.getListOfSpecies()}
        ruled = {r.getVariable() for r in model.getListOfRules() if r.isAssignment()}
        rated = {r.getVariable() for r in model.getListOfRules() if r.isRate()}
        floating = [
            sid
            for sid, s in species.items()
            if not s.getBoundaryCondition() and not s.getConstant() and sid not in ruled
        ]
        if not floating:
            raise SBMLError(f"{where}: the model has no floating species (nothing to simulate)")
        if states is None:
            states = floating
        states = [str(s) for s in states]
        for sid in states:
            if sid not in species:
                raise SBMLError(
                    f"system.states: {self.path}: unknown species '{sid}' (floating: "
                    f"{', '.join(floating)})"
                )
            if sid not in floating:
                raise SBMLError(
                    f"system.states: {self.path}: '{sid}' is not a floating species (floating: "
                    f"{', '.join(floating)})"
                )
        if len(set(states)) != len(states) or not states:
            raise SBMLError(f"system.states: {self.path}: must name distinct species, got {states}")
        parameters = {p.getId(): p for p in model.getListOfParameters()}
        inputs = [str(i) for i in inputs]
        if not inputs or len(set(inputs)) != len(inputs):
            raise SBMLError(f"system.inputs: {self.path}: must name distinct ids, got {inputs}")
        boundary = [s for s in species if species[s].getBoundaryCondition()]
        for uid in inputs:
            known = uid in parameters or uid in species or model.getElementBySId(uid) is not None
            if not known:
                raise SBMLError(
                    f"system.inputs: {self.path}: unknown id '{uid}' (global parameters: "
                    f"{', '.join(parameters) or 'none'}; boundary species: "
                    f"{', '.join(boundary) or 'none'})"
                )
            if not (uid in parameters or uid in boundary) or uid in ruled | rated:
                raise SBMLError(
                    f"system.inputs: {self.path}: '{uid}' is not a global parameter or boundary "
                    "species held constant (not set by a rule)"
                )
        self.state_names = tuple(states)
        self.input_names = tuple(inputs)
        self._input_keys = [  # roadrunner's names: a boundary species by its concentration
            f"[{u}]" if u in species and not species[u].getHasOnlySubstanceUnits() else u
            for u in inputs
        ]
        held = [s for s in floating if s not in states]
        for sid in held:  # held at its initial value, on both paths
            species[sid].setBoundaryCondition(True)
        self.held_species = tuple(held)
        initial = {p.getId() for p in model.getListOfInitialAssignments()}
        self.default_params = {
            pid: p.getValue()
            for pid, p in parameters.items()
            if pid not in inputs and pid not in ruled | rated and pid not in initial
        }
        if input_scale not in INPUT_SCALES:
            raise ValueError(
                f"system.input_scale: must be one of {list(INPUT_SCALES)}, got {input_scale!r}"
            )
        self.input_scale = input_scale
        super().__init__(x0=x0, **system_keys)
        if input_scale == "log" and np.any(self.input_low <= 0):
            raise ValueError(
                f"system.input_scale: log needs system.input_low > 0, got {self.input_low.tolist()}"
            )
        for pid, value in self.params.items():
            parameters[pid].setValue(value)
        import libsbml

        self.sbml = libsbml.writeSBMLToString(doc)
        # states in amounts (hasOnlySubstanceUnits), else concentrations
        self._amount_states = np.array([species[s].getHasOnlySubstanceUnits() for s in states])
        self._rr = None
        self._values = self._model_values(model, self.roadrunner())
        self._compile(model, ruled, rated, outputs, where)
        if self.x0 is None:  # the model's initial state
            self.x0 = np.array([self._values[s] for s in states])
        self._laws = elementary_conservation_laws(self._scaled_stoichiometry)

    @staticmethod
    def _check_supported(model, where: str, integrator: str) -> None:
        """Refuse what the translated right-hand side cannot represent."""
        if model.getNumEvents() and integrator != "cvode":
            raise SBMLError(
                f"{where}: the model has events: only system.integrator=cvode simulates them"
            )
        if model.getNumEvents():
            log.warning(
                "%s: events are simulated by CVODE only; steady states (verification) use the "
                "translated rhs without them",
                where,
            )
        for rule in model.getListOfRules():
            if rule.isAlgebraic():
                raise SBMLError(f"{where}: algebraic rules are not supported")
        if model.isSetConversionFactor() or any(
            s.isSetConversionFactor() for s in model.getListOfSpecies()
        ):
            raise SBMLError(f"{where}: conversion factors are not supported")
        for r in model.getListOfReactions():
            if r.isSetFast() and r.getFast():
                raise SBMLError(f"{where}: reaction '{r.getId()}' is fast: not supported")
            if not r.isSetKineticLaw() or r.getKineticLaw().getMath() is None:
                raise SBMLError(f"{where}: reaction '{r.getId()}' has no kinetic law")
            for ref in (*r.getListOfReactants(), *r.getListOfProducts()):
                if ref.isSetStoichiometryMath() or (
                    ref.isSetId() and model.getRule(ref.getId()) is not None
                ):
                    raise SBMLError(
                        f"{where}: reaction '{r.getId()}': variable stoichiometry is not supported"
                    )

    def _model_values(self, model, rr) -> dict[str, float]:
        """Numeric values of every constant the formulas use, as roadrunner computes them
        (initial assignments included): species (concentration, or amount where
        ``hasOnlySubstanceUnits``), parameters and compartment sizes."""
        values: dict[str, float] = {}
        for c in model.getListOfCompartments():
            values[c.getId()] = float(rr.getValue(c.getId()))
        for p in model.getListOfParameters():
            values[p.getId()] = float(rr.getValue(p.getId()))
        for s in model.getListOfSpecies():
            sid = s.getId()
            key = sid if s.getHasOnlySubstanceUnits() else f"[{sid}]"
            values[sid] = float(rr.getValue(key))
        return values

    def _compile(self, model, ruled: set, rated: set, outputs, where: str) -> None:
        """Generate and compile the vectorised right-hand side (and the outputs)."""
        names: dict[str, str] = {}
        consts: dict[str, float] = {}
        for sid, value in self._values.items():
            names[sid] = f"c_{sid}"
            consts[f"c_{sid}"] = value
        for i, sid in enumerate(self.state_names):
            names[sid] = f"x_{i}"
        for j, uid in enumerate(self.input_names):
            names[uid] = f"u_{j}"
        for var in ruled:
            names[var] = f"a_{var}"
        for r in model.getListOfReactions():
            names.setdefault(r.getId(), f"r_{r.getId()}")
        translate = _Translator(names, where)
        lines: list[str] = []
        for fd in model.getListOfFunctionDefinitions():  # lambdas, defined before use
            lam = fd.getMath()
            args = [lam.getChild(i).getName() for i in range(lam.getNumBvars())]
            local = {a: f"b_{a}" for a in args}
            body = translate(lam.getChild(lam.getNumChildren() - 1), local)
            names[f"{fd.getId()}()"] = f"f_{fd.getId()}"
            lines.append(f"def f_{fd.getId()}({', '.join(local.values())}):\n    return {body}")
        body = [
            "x = np.asarray(x, float)",
            "u = np.asarray(u, float)",
            "shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])",
            *(f"x_{i} = x[..., {i}]" for i in range(self.n_states)),
            *(f"u_{j} = u[..., {j}]" for j in range(self.n_inputs)),
        ]
        rules = {r.getVariable(): r for r in model.getListOfRules() if r.isAssignment()}
        deps = {v: _symbols(r.getMath()) & set(rules) for v, r in rules.items()}
        try:
            order = list(graphlib.TopologicalSorter(deps).static_order())
        except graphlib.CycleError as err:
            raise SBMLError(f"{where}: assignment rules form a loop: {err.args[1]}") from None
        body += [f"a_{v} = {translate(rules[v].getMath())}" for v in order]
        stoich = np.zeros((self.n_states, model.getNumReactions()))
        index = {s: i for i, s in enumerate(self.state_names)}
        for j, r in enumerate(model.getListOfReactions()):
            law = r.getKineticLaw()
            local = {p.getId(): f"({p.getValue()!r})" for p in law.getListOfParameters()}
            local.update({p.getId(): f"({p.getValue()!r})" for p in law.getListOfLocalParameters()})
            body.append(f"r_{r.getId()} = {translate(law.getMath(), local)}")
            for sign, refs in ((-1.0, r.getListOfReactants()), (1.0, r.getListOfProducts())):
                for ref in refs:
                    if ref.getSpecies() in index:
                        st = ref.getStoichiometry() if ref.isSetStoichiometry() else 1.0
                        stoich[index[ref.getSpecies()], j] += sign * (1.0 if math.isnan(st) else st)
        reactions = [r.getId() for r in model.getListOfReactions()]
        rates = {r.getVariable(): r for r in model.getListOfRules() if r.isRate()}
        for v in rated:
            if v not in index:
                raise SBMLError(
                    f"{where}: rate rule on '{v}': only rate rules on state species are supported"
                )
        body.append(f"out = np.empty((*shape, {self.n_states}))")
        scaled = np.zeros_like(stoich)
        for i, sid in enumerate(self.state_names):
            comp = model.getSpecies(sid).getCompartment()
            vol = 1.0 if self._amount_states[i] else self._values[comp]
            if not self._amount_states[i] and not vol > 0:
                raise SBMLError(f"{where}: compartment '{comp}' of '{sid}' has size {vol}")
            if sid in rates:
                expr = translate(rates[sid].getMath())
            else:
                terms = [
                    _term(float(stoich[i, j]), f"r_{reactions[j]}")
                    for j in np.flatnonzero(stoich[i])
                ]
                expr = f"({' '.join(terms)}) / {vol!r}" if terms else "0.0"
                scaled[i] = stoich[i] / vol
            body.append(f"out[..., {i}] = {expr}")
        body.append("return out")
        for i, sid in enumerate(self.state_names):
            if sid in rates:  # nothing conserved through a species under a rate rule
                scaled = np.hstack([scaled, np.eye(self.n_states)[:, [i]]])
        self._scaled_stoichiometry = scaled
        self.output_names = tuple(str(o) for o in (outputs or ()))
        for oid in self.output_names:
            if oid not in names:
                raise SBMLError(f"system.outputs: {self.path}: unknown id '{oid}'")
        out_body = [*body[:-2]]
        out_body.append(
            "return np.stack(np.broadcast_arrays("
            + "".join(f"{names[o]}, " for o in self.output_names)
            + "np.zeros(shape)), -1)[..., :-1]"
        )
        lines.append("def rhs(x, u):\n" + "\n".join(f"    {b}" for b in body))
        lines.append("def outputs(x, u):\n" + "\n".join(f"    {b}" for b in out_body))
        self._source = "\n\n".join(lines)
        self._consts = consts
        self._bind()

    def _bind(self) -> None:
        namespace = {"np": np, "_factorial": _factorial, **self._consts}
        exec(compile(self._source, f"<sbml {self.path}>", "exec"), namespace)  # noqa: S102
        self._rhs: Callable = namespace["rhs"]
        self._outputs: Callable = namespace["outputs"]

    def rhs(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """dx/dt from the model's kinetic laws and rules (vectorised over leading axes)."""
        return self._rhs(x, u)

    def output_values(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The ``outputs`` ids' values (..., k) at states ``x`` and inputs ``u``."""
        return self._outputs(x, u)

    def conservation_laws(self) -> np.ndarray | None:
        """Conserved totals from the stoichiometry (rows c with c @ f(x, u) = 0), or None."""
        return None if self._laws is None else self._laws.copy()

    def roadrunner(self):
        """The libroadrunner instance of the model (params applied, omitted species held)."""
        if self._rr is None:
            import roadrunner

            try:
                rr = roadrunner.RoadRunner(self.sbml)
            except RuntimeError as err:
                msg = " ".join(str(err).split())
                raise SBMLError(f"{self._where}: libroadrunner cannot load it ({msg})") from None
            rr.integrator.relative_tolerance = CVODE_RTOL
            rr.integrator.absolute_tolerance = CVODE_ATOL
            rr.integrator.maximum_num_steps = 100000
            ids = list(rr.model.getFloatingSpeciesIds())
            self._rr_order = np.array([ids.index(s) for s in self.state_names])
            self._selections = [  # roadrunner's names of the states
                s if self._amount_states[i] else f"[{s}]" for i, s in enumerate(self.state_names)
            ]
            self._rr = rr
        return self._rr

    def _set_state(self, rr, x: np.ndarray) -> None:
        """Put state ``x`` (n,) into roadrunner (concentrations, amounts where flagged)."""
        for i, key in enumerate(self._selections):
            rr.setValue(key, float(x[i]))

    def simulate_cvode(
        self, x0: np.ndarray, u, n_steps: int, dt: float | None = None
    ) -> np.ndarray:
        """`ssprog.simulate.rk4`'s contract by libroadrunner's CVODE, one trajectory at a
        time: a constant input (N, m) in one call, a zero-order-hold sequence (N, T, m) in one
        call per stretch where it is constant, a callable ``u(t)`` held at its value in the
        middle of each sample interval. Returns (N, n_steps + 1, n)."""
        dt = self.dt if dt is None else float(dt)
        x = np.atleast_2d(np.asarray(x0, float))
        N = x.shape[0]
        if callable(u):
            mid = (np.arange(n_steps) + 0.5) * dt
            seq = np.stack([np.broadcast_to(u(t), (N, self.n_inputs)) for t in mid], 1)
        else:
            seq = np.asarray(u, float)
            if seq.ndim == 1:
                seq = np.broadcast_to(seq, (N, self.n_inputs))
            if seq.ndim == 2:
                seq = np.broadcast_to(seq[:, None], (N, max(n_steps, 1), self.n_inputs))
            if seq.shape[1] < n_steps:
                raise ValueError(f"input sequence has {seq.shape[1]} steps, need {n_steps}")
        rr, keys = self.roadrunner(), self._input_keys
        out = np.empty((N, n_steps + 1, self.n_states))
        out[:, 0] = x
        for i in range(N):
            rr.resetAll()  # parameters too: an event of the last trajectory may have set one
            self._set_state(rr, x[i])
            k = 0
            while k < n_steps:
                stop = k + 1
                while stop < n_steps and np.array_equal(seq[i, stop], seq[i, k]):
                    stop += 1
                for key, value in zip(keys, seq[i, k], strict=True):
                    rr.setValue(key, float(value))
                try:
                    res = rr.simulate(k * dt, stop * dt, stop - k + 1, self._selections)
                except RuntimeError as err:
                    msg = " ".join(str(err).split())[:300]
                    raise RuntimeError(
                        f"system.integrator=cvode: {msg} (trajectory {i}, steps {k}-{stop})"
                    ) from None
                out[i, k + 1 : stop + 1] = np.asarray(res)[1:]
                k = stop
        return out

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        for key in ("_rr", "_rhs", "_outputs"):
            state.pop(key, None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._rr = None
        self._bind()


def _term(coefficient: float, rate: str) -> str:
    """``+ rate``, ``- rate`` or ``+ c * rate`` of a stoichiometric coefficient."""
    sign = "-" if coefficient < 0 else "+"
    size = abs(coefficient)
    return f"{sign} {rate}" if size == 1.0 else f"{sign} {size!r} * {rate}"


def _symbols(ast) -> set[str]:
    """The identifiers an AST refers to."""
    if ast is None:
        return set()
    import libsbml

    out = {ast.getName()} if ast.getType() == libsbml.AST_NAME else set()
    for i in range(ast.getNumChildren()):
        out |= _symbols(ast.getChild(i))
    return out
