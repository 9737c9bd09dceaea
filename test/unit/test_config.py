"""The parameter table is the one source: typed frozen views, one default per value, validation per node."""
import ast
import dataclasses
from pathlib import Path

import pytest

from fts_control.core import config as C
from fts_control.core import params as P

ROOT = Path(__file__).resolve().parents[2]
#: where classes might keep a default of their own: the core (but the table itself) and the simulated plant
SCANNED = sorted(p for d in ("fts_control/core", "fts_sim") for p in (ROOT / d).glob("*.py")
                 if p.name != "params.py")
# a parameter's last name (kp, eta_max, rpm...) or its whole name with "_" (safety_slew_rate); "path" (of
# persistence.path) is left out: every file API has a path, and none of them is the learned signal's file
LEAVES = ({s.name.rsplit(".", 1)[-1] for s in P.SPECS} | {s.name.replace(".", "_") for s in P.SPECS}) - {"path"}


def _literal(node: ast.AST | None) -> bool:
    """A number, bool or string written as the default (a -1.0 is a UnaryOp on a Constant)."""
    if isinstance(node, ast.UnaryOp):
        node = node.operand
    return isinstance(node, ast.Constant) and node.value is not None


def _second_defaults(path: Path, root: Path = ROOT) -> list[str]:
    tree = ast.parse(path.read_text())
    found = []
    for node in ast.walk(tree):
        where = f"{path.relative_to(root)}:{getattr(node, 'lineno', 0)}"
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "get"
                and len(node.args) == 2 and isinstance(node.args[0], ast.Constant)
                and node.args[0].value in P.SPEC_BY_NAME):
            found.append(f"{where}: .get({node.args[0].value!r}, default)")
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            args = node.args.args + node.args.kwonlyargs
            defaults = [None] * (len(node.args.args) - len(node.args.defaults)) + node.args.defaults \
                + node.args.kw_defaults
            for a, d in zip(args, defaults, strict=True):
                if a.arg in LEAVES and _literal(d):
                    found.append(f"{where}: {node.name}({a.arg}={ast.unparse(d)})")
        if isinstance(node, ast.ClassDef):
            for st in node.body:
                if isinstance(st, ast.AnnAssign) and isinstance(st.target, ast.Name) and st.target.id in LEAVES \
                        and _literal(st.value):
                    found.append(f"{where}: {node.name}.{st.target.id} = {ast.unparse(st.value)}")
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id.startswith("DEFAULT_")
                                                and t.id[8:].lower() in LEAVES for t in node.targets):
            found.append(f"{where}: {ast.unparse(node.targets[0])}")
    return found


def test_no_module_keeps_a_default_of_a_table_value():
    """Exactly one default per value: the table's.  No p.get(name, default), no default argument, field or
    DEFAULT_ constant named after a parameter, anywhere in the core or the plant."""
    assert SCANNED and any(p.name == "controller.py" for p in SCANNED)
    found = [f for p in SCANNED for f in _second_defaults(p)]
    assert not found, "\n".join(found)


def test_the_scan_would_see_a_second_default(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("DEFAULT_SLEW_RATE = 2e4\n"
                   "def f(p, accel_noise=2.0, *, save_period=5.0):\n    return p.get('u_min', -10.0)\n"
                   "class G:\n    kp: float = 1.0\n")
    assert len(_second_defaults(bad, tmp_path)) == 5


@pytest.mark.parametrize("view", C.VIEWS, ids=lambda v: v.__name__)
def test_every_view_reads_table_names_only_and_is_frozen(view):
    names = view.param_names()
    assert names and set(names) <= set(P.SPEC_BY_NAME)
    assert all(f.default is dataclasses.MISSING for f in dataclasses.fields(view))   # no defaults of its own
    v = view.from_params(P.defaults())
    f0 = dataclasses.fields(view)[0].name
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(v, f0, None)
    assert view.from_params(P.defaults()) == v


def test_a_view_holds_the_validated_values():
    p = P.load("nominal", overrides={"smc.lambda1": 500.0, "reference.harmonic_orders": [3.0, 5.0],
                                     "reference.harmonic_amplitudes": [1e-6, 2e-6],
                                     "reference.harmonic_phases": [0.0, 0.1]})
    assert C.SmcGains.from_params(p).lambda1 == 500.0
    assert C.ReferenceConfig.from_params(p).harmonic_orders == (3.0, 5.0)
    assert C.OutputLimits.from_params(p).anti_windup is C.AntiWindup.CONDITIONAL_INTEGRATION
    assert C.PathLimits.from_params(p).dac_range == 10.0


def test_each_node_validates_its_own_and_the_shared_parameters_only():
    ctl, sim, sup = (P.node_names(n) for n in P.NODES)
    assert "law" in ctl and "law" not in sim | sup and "plant.a1" in sim and "plant.a1" not in ctl | sup
    assert P.shared_names() == {"scenario", "sample_time", "reference.cycles_per_rev", "spindle.rpm",
                                "reference.kind", "reference.amplitude", "reference.offset", "reference.phase",
                                "reference.harmonic_orders", "reference.harmonic_amplitudes",
                                "reference.harmonic_phases", "reference.table_file", "reference.stroke",
                                "model.a1", "model.a2", "model.b", "u_min", "u_max", "max_extrapolation",
                                "reference.table_dirs", "safety.stamp_window", "safety.stamp_follow",
                                "safety.phase_tolerance", "dac.on_missing", "dac.extrapolate_max",
                                "dac.extrapolate_slew"}
    assert {"spindle.rpm"} <= ctl & sim & sup
    for node in P.NODES:                                    # what the ROS bridge declares, by label
        assert {s.name for s in P.SPECS if s.node in P.roles(node)} == P.node_names(node)
    p = P.load("nominal", overrides={"spindle.rpm": 600.0, "plant.a1": 2.5e6}, node="controller")
    assert set(p) == ctl and p["spindle.rpm"] == 600.0
    s = P.validate({"spindle.rpm": 600.0, "law": "pid", "pid.kp": -1.0}, node="simulator")
    assert set(s) == sim and s["spindle.rpm"] == 600.0      # another node's values are not its business
    with pytest.raises(P.ParameterError, match="unknown parameter 'nope'"):
        P.validate({"nope": 1.0}, node="simulator")
    with pytest.raises(P.ParameterError, match="u_min"):
        P.validate({"u_min": 0.0, "u_max": 0.0}, node="supervisor")
    with pytest.raises(ValueError, match="unknown node"):
        P.roles("cnc")
