"""The Python API (`import modrob`, the wheel of host/py) against Pinocchio.

For the LWA-4P assemblies I, II, III of the bundled file: Pinocchio loads the URDF that
`Model.urdf()` returns, with `model.armature` set to k_r^2 I_m read from the characterization
file itself (data/modules/schunk-lwa4p.toml, parsed here with tomllib: URDF has no rotor inertia);
at random states `rnea`, `gravity`, `mass_matrix`, `forward_kinematics` and `tool_pose` must
agree with `pin.rnea`, `pin.computeGeneralizedGravity`, `pin.crba` (+ armature) and the placements
of the URDF's `body0_*`, `dh<k>` and `tool` frames within 1e-9 (1 + max|pinocchio|).
Then the error cases: shapes, non-finite entries, unknown assemblies, bad files, bad record bytes,
each raising the documented exception with a message naming what and where.

Run: `pytest tests/py/test_python_api.py` with the wheel installed
(host/modrob/tests/python_api.rs builds it, installs it in a venv and runs this file).
"""
import os
import tomllib

import numpy as np
import pinocchio as pin
import pytest

import modrob

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
LWA4P = os.path.join(ROOT, "data", "modules", "schunk-lwa4p.toml")
TOL = 1e-9


def armature(toml_path, assembly):
    """k_r^2 I_m per joint, from the f32-rounded record values of the characterization file."""
    with open(toml_path, "rb") as f:
        doc = tomllib.load(f)
    mods = {m["name"]: m for m in doc["module"]}
    asm = next(a for a in doc["assembly"] if a["name"] == assembly)
    out = []
    for name in asm["modules"]:
        m = mods[name]
        if m["kind"] == "joint":
            kr = float(np.float32(m["joint"]["gear_ratio"]))
            im = float(np.float32(m["joint"]["rotor_inertia"]))
            out.append(kr * kr * im)
    return np.array(out)


def close(ours, theirs, what):
    ours, theirs = np.asarray(ours), np.asarray(theirs)
    assert ours.shape == theirs.shape, f"{what}: shape {ours.shape} vs pinocchio {theirs.shape}"
    tol = TOL * (1.0 + np.max(np.abs(theirs)))
    err = np.max(np.abs(ours - theirs))
    assert err <= tol, f"{what}: max deviation {err:.3e} > {tol:.3e}\nours\n{ours}\npinocchio\n{theirs}"


@pytest.mark.parametrize("assembly", ["I", "II", "III"])
def test_against_pinocchio(assembly):
    model = modrob.Model.from_file(assembly=assembly)
    assert model.assembly == assembly
    arm = armature(LWA4P, assembly)
    pm = pin.buildModelFromXML(model.urdf())
    assert pm.nq == model.dof == len(arm), (
        f"assembly {assembly}: pinocchio nq {pm.nq}, modrob dof {model.dof}, file {len(arm)} joints"
    )
    pm.armature = arm
    data = pm.createData()
    body0 = next(f.name for f in pm.frames if f.name.startswith("body0"))
    frame_ids = [pm.getFrameId(body0)] + [pm.getFrameId(f"dh{k}") for k in range(1, model.dof + 1)]
    tool = pm.getFrameId("tool")
    rng = np.random.default_rng(17 + ord(assembly[-1]))
    for k in range(10):
        q = rng.uniform(-3.1, 3.1, model.dof)
        qd = rng.uniform(-2.5, 2.5, model.dof)
        qdd = rng.uniform(-5.0, 5.0, model.dof)
        at = f"assembly {assembly} state {k}"
        # Pinocchio's rnea adds armature * qdd; ours is rigid body only.
        close(model.rnea(q, qd, qdd), pin.rnea(pm, data, q, qd, qdd) - pm.armature * qdd, f"{at}: rnea")
        close(model.gravity(q), pin.computeGeneralizedGravity(pm, data, q), f"{at}: gravity")
        m = pin.crba(pm, data, q)
        m = np.triu(m) + np.triu(m, 1).T
        close(model.mass_matrix(q), m, f"{at}: mass matrix")
        pin.framesForwardKinematics(pm, data, q)
        frames = model.forward_kinematics(q)
        assert frames.shape == (model.dof + 1, 4, 4)
        for i, fid in enumerate(frame_ids):
            close(frames[i], data.oMf[fid].homogeneous, f"{at}: D-H frame {i}")
        close(model.tool_pose(q), data.oMf[tool].homogeneous, f"{at}: tool pose")


def test_records_round_trip_to_the_same_model():
    f = modrob.CharacterizationFile()
    assert f.origin == modrob.BUNDLED_LWA4P
    assert f.assemblies == ["I", "II", "III"]
    records = f.records("I")
    assert len(records) == 9 and all(isinstance(r, bytes) for r in records)
    a, b = modrob.Model.from_records(records), f.model("I")
    assert a.joint_names == b.joint_names == ["PB1.1", "PB1.2", "PB2.1", "PB2.2", "PB3.1", "PB3.2"]
    q = np.linspace(-1.0, 1.0, 6)
    np.testing.assert_array_equal(a.mass_matrix(q), b.mass_matrix(q))
    np.testing.assert_array_equal(a.tool_pose(q), modrob.Model.from_file(LWA4P, "I").tool_pose(q))


def test_lists_are_accepted_and_results_are_arrays():
    model = modrob.Model.from_file(assembly="I")
    g = model.gravity([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    assert isinstance(g, np.ndarray) and g.shape == (6,) and g.dtype == np.float64


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda m: m.gravity(np.zeros(5)), "q: expected shape (6,) (one value per joint), got (5,)"),
        (lambda m: m.mass_matrix(np.zeros((2, 3))), "q: expected shape (6,) (one value per joint), got (2, 3)"),
        (lambda m: m.rnea(np.zeros(6), np.zeros(7), np.zeros(6)), "qd: expected shape (6,)"),
        (lambda m: m.rnea(np.zeros(6), np.zeros(6), np.zeros(())), "qdd: expected shape (6,) (one value per joint), got ()"),
        (lambda m: m.forward_kinematics([0, 0, float("nan"), 0, 0, 0]), "q[2] is not finite (NaN)"),
        (lambda m: m.tool_pose([0, 0, 0, 0, 0, float("inf")]), "q[5] is not finite (inf)"),
        (lambda m: m.gravity(["a"] * 6), "q: expected an array of 6 floats"),
    ],
)
def test_bad_arrays_raise_value_error(call, message):
    model = modrob.Model.from_file(assembly="I")
    with pytest.raises(ValueError) as e:
        call(model)
    assert message in str(e.value)


def test_unknown_assembly():
    with pytest.raises(modrob.CharacterizationError) as e:
        modrob.Model.from_file(assembly="IV")
    assert str(e.value) == '<bundled schunk-lwa4p.toml>: no assembly named "IV" (the file has: I, II, III)'


def test_missing_and_invalid_files(tmp_path):
    missing = tmp_path / "nope.toml"
    with pytest.raises(modrob.CharacterizationError) as e:
        modrob.CharacterizationFile(missing)
    assert f"{missing}: cannot read" in str(e.value)
    # A real module made impossible: a negative mass, named by module, serial and field.
    text = open(LWA4P).read().replace("mass = 3.9", "mass = -3.9", 1)
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    with pytest.raises(modrob.CharacterizationError) as e:
        modrob.Model.from_file(bad, "I")
    msg = str(e.value)
    assert msg.startswith(f"{bad}: ") and "module PB1.1 (serial 1001)" in msg and "mass" in msg, msg
    with pytest.raises(modrob.CharacterizationError) as e:
        modrob.CharacterizationFile.parse("this is = = not toml", origin="inline")
    assert str(e.value).startswith("inline: "), str(e.value)


def test_bad_record_bytes():
    records = modrob.CharacterizationFile().records("I")
    broken = list(records)
    b = bytearray(broken[3])
    b[10] ^= 0xFF
    broken[3] = bytes(b)
    with pytest.raises(modrob.RecordError) as e:
        modrob.Model.from_records(broken)
    assert str(e.value).startswith("records[3]: ") and "CRC" in str(e.value), str(e.value)
    with pytest.raises(modrob.RecordError) as e:
        modrob.Model.from_records([records[0], b"\x01\x02"])
    assert str(e.value).startswith("records[1]: record too short: 2 bytes"), str(e.value)
    assert issubclass(modrob.RecordError, modrob.ModrobError)


def test_synthesis_errors():
    records = modrob.CharacterizationFile().records("I")
    with pytest.raises(modrob.SynthesisError) as e:
        modrob.Model.from_records([])
    assert str(e.value) == "assembly has no modules"
    # The end-effector (last of assembly I) moved to the front.
    with pytest.raises(modrob.SynthesisError) as e:
        modrob.Model.from_records([records[-1]] + records[:-1])
    assert "an end-effector must be the last module" in str(e.value) and "chain position 0" in str(e.value)
    # Links only: no joint.
    links = [r for r in records][2:3]
    with pytest.raises(modrob.SynthesisError) as e:
        modrob.Model.from_records(links)
    assert str(e.value) == "assembly has no joint module"
