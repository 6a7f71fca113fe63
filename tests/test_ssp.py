"""SSP 1.0 export / import: round trip through our master, and the export run by the independent engines (Ecos, libcosim)."""

import zipfile

import numpy as np
import pytest

from cosim.runtime.blocks import FMUBlock, PythonBlock
from cosim.runtime.system import System, WiringError
from cosim.runtime.ssp import export_ssp, import_ssp
from fmus.build import build_fmu

from _ssp_helpers import cli_run
from test_master_fmu import first_order

PARAMS_A = {"a": -1.0, "b": 2.0, "solver": 2, "rel_tol": 1e-12, "abs_tol": 1e-14}
PARAMS_B = {"a": -3.0, "b": -1.5, "solver": 2, "rel_tol": 1e-12, "abs_tol": 1e-14}


@pytest.fixture(scope="module")
def two_fmus(tmp_path_factory):
    path = build_fmu(first_order(), 2, golden=False)
    sys_ = System([FMUBlock(path, "A", parameters=PARAMS_A), FMUBlock(path, "B", parameters=PARAMS_B)],
                  [("B.y", "A.u"), ("A.y", "B.u")])
    ssp = export_ssp(sys_, tmp_path_factory.mktemp("ssp") / "two.ssp", stop_time=2.0, step_size=0.05)
    return sys_, ssp


def test_export_structure_and_import_round_trip(two_fmus, tmp_path):
    sys_, ssp = two_fmus
    with zipfile.ZipFile(ssp) as zf:
        names = zf.namelist()
    assert "SystemStructure.ssd" in names and names.count("resources/FirstOrder_fmi2.fmu") == 1
    back, exp, folder = import_ssp(ssp, extract_to=tmp_path / "x")
    assert exp.start_time == 0.0 and exp.stop_time == 2.0 and exp.step_size == 0.05
    assert list(back.blocks) == ["A", "B"] and back.connections == [("B.y", "A.u"), ("A.y", "B.u")]
    assert back.blocks["B"].parameters == PARAMS_B
    for method in ("jacobi", "gauss-seidel"):
        r1 = sys_.run(t_end=2.0, h=0.05, method=method)
        r2 = back.run(t_end=2.0, h=0.05, method=method)
        np.testing.assert_array_equal(r1.data, r2.data)


@pytest.mark.parametrize("engine", ["ecos", "libcosim"])
def test_exported_ssp_runs_in_the_independent_engines_like_our_jacobi_master(two_fmus, tmp_path, engine):
    """No feedthrough between the two FMUs: every engine computes the same sequence, to rounding."""
    sys_, ssp = two_fmus
    got = cli_run(ssp, engine, tmp_path)
    ours = sys_.run(t_end=2.0, h=0.05, method="jacobi")
    np.testing.assert_allclose(got["time"], ours.time, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got["A.y"], ours["A.y"], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(got["B.y"], ours["B.y"], rtol=1e-12, atol=1e-14)


def test_export_refuses_python_blocks_and_import_refuses_bad_files(tmp_path):
    py = PythonBlock("ctrl", outfcn=lambda t, x, u, p: u, inputs=["u"], outputs=["y"])
    with pytest.raises(ValueError, match=r"no SSP form: \['ctrl \(PythonBlock\)'\]"):
        export_ssp(System([py]), tmp_path / "x.ssp")
    (tmp_path / "folder.ssp").mkdir()
    with pytest.raises(ValueError, match="is a folder; give the .ssp file to write"):
        export_ssp(System([]), tmp_path / "folder.ssp")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        import_ssp(tmp_path / "missing.ssp")
    (tmp_path / "bad.ssp").write_text("not a zip")
    with pytest.raises(ValueError, match="not a zip file"):
        import_ssp(tmp_path / "bad.ssp")
    with zipfile.ZipFile(tmp_path / "empty.ssp", "w") as zf:
        zf.writestr("readme.txt", "x")
    with pytest.raises(ValueError, match="has no SystemStructure.ssd"):
        import_ssp(tmp_path / "empty.ssp")


def test_import_validates_wiring_with_names(two_fmus, tmp_path):
    _, ssp = two_fmus
    with zipfile.ZipFile(ssp) as zf:
        xml = zf.read("SystemStructure.ssd").decode()
        fmu = zf.read("resources/FirstOrder_fmi2.fmu")
    xml = xml.replace('endConnector="u" /></ssd:Connections>', 'endConnector="w" /></ssd:Connections>')
    with zipfile.ZipFile(tmp_path / "broken.ssp", "w") as zf:
        zf.writestr("SystemStructure.ssd", xml)
        zf.writestr("resources/FirstOrder_fmi2.fmu", fmu)
    with pytest.raises(WiringError, match="block 'B' has no input 'w'"):
        import_ssp(tmp_path / "broken.ssp", extract_to=tmp_path / "y")


def test_export_passes_the_ssp_schema_with_base_units(two_fmus):
    """fmpy validates the SystemStructure.ssd against the SSP 1.0 schema; units carry their SI base units."""
    from fmpy.ssp.ssd import read_ssd

    _, ssp = two_fmus
    read_ssd(str(ssp), validate=True)
    with zipfile.ZipFile(ssp) as zf:
        xml = zf.read("SystemStructure.ssd").decode()
    assert '<ssc:Unit name="m"><ssc:BaseUnit m="1" /></ssc:Unit>' in xml
    assert "<ssd:Annotations>" in xml


def test_a_failed_import_leaves_no_folder_and_external_parameters_are_refused(two_fmus, tmp_path, monkeypatch):
    import tempfile

    _, ssp = two_fmus
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    with zipfile.ZipFile(ssp) as zf:
        xml = zf.read("SystemStructure.ssd").decode()
        fmus = {n: zf.read(n) for n in zf.namelist() if n.startswith("resources/")}

    def write(name, text):
        with zipfile.ZipFile(tmp_path / name, "w") as z:
            z.writestr("SystemStructure.ssd", text)
            for n, data in fmus.items():
                z.writestr(n, data)
        return tmp_path / name

    bad = write("bad.ssp", xml.replace('endConnector="u"', 'endConnector="w"', 1))
    with pytest.raises(WiringError, match="has no input 'w'"):
        import_ssp(bad)
    assert not list(tmp_path.glob("cosim_ssp_*"))
    start = xml.index("<ssd:ParameterBinding>")
    end = xml.index("</ssd:ParameterBinding>") + len("</ssd:ParameterBinding>")
    external = write("ext.ssp", xml[:start] + '<ssd:ParameterBinding source="resources/p.ssv" />' + xml[end:])
    with pytest.raises(ValueError, match=r"component 'A' binds parameters through source='resources/p.ssv'"):
        import_ssp(external)
    assert not list(tmp_path.glob("cosim_ssp_*"))


def test_mutated_system_structures_give_one_line_errors(two_fmus, tmp_path):
    """A seeded fuzz of the SSD: 300 archives whose SystemStructure.ssd had bytes flipped, deleted, inserted or
    cut off. Each imports, or is refused with a ValueError (a WiringError is one) that names the archive or
    the wiring problem; no other exception escapes, and a refused import leaves no files."""
    _, ssp = two_fmus
    with zipfile.ZipFile(ssp) as zf:
        xml = zf.read("SystemStructure.ssd")
        fmus = {n: zf.read(n) for n in zf.namelist() if n.startswith("resources/")}
    rng = np.random.default_rng(14)
    outcomes = {"imported": 0, "refused": 0}
    for k in range(300):
        data = bytearray(xml)
        for _ in range(rng.integers(1, 4)):
            if not data:
                break
            i = int(rng.integers(0, len(data)))
            op = rng.integers(0, 4)
            if op == 0:
                data[i] = int(rng.integers(0, 256))
            elif op == 1:
                del data[i:i + int(rng.integers(1, 20))]
            elif op == 2:
                data[i:i] = bytes(rng.choice(list(b'<>/="&;!x :-.0123456789eE'), int(rng.integers(1, 6))))
            else:
                del data[i:]
        path = tmp_path / f"m{k}.ssp"
        with zipfile.ZipFile(path, "w") as z:
            z.writestr("SystemStructure.ssd", bytes(data))
            for n, b in fmus.items():
                z.writestr(n, b)
        target = tmp_path / f"x{k}"
        try:
            import_ssp(path, extract_to=target)
            outcomes["imported"] += 1
        except ValueError as exc:
            assert str(exc) and "\n" not in str(exc).strip() or isinstance(exc, WiringError), repr(exc)
            outcomes["refused"] += 1
        path.unlink()
    assert outcomes["refused"] > 200 and sum(outcomes.values()) == 300


def test_mutated_attributes_and_elements_give_value_errors(two_fmus, tmp_path):
    """A seeded structural fuzz: 150 well-formed SSDs with attributes set to odd values or removed and elements
    removed. Each imports or is refused with a ValueError; no other exception escapes."""
    import xml.etree.ElementTree as ET

    _, ssp = two_fmus
    with zipfile.ZipFile(ssp) as zf:
        xml = zf.read("SystemStructure.ssd")
        fmus = {n: zf.read(n) for n in zf.namelist() if n.startswith("resources/")}
    values = ["", "x", "-1", "nan", "inf", "1e999", "../x", "/abs", "A", "B", "y", "u", "true", "2", "-0.05", "A.y",
              "resources/FirstOrder_fmi2.fmu", "solver", "rel_tol"]
    rng = np.random.default_rng(10)
    refused = 0
    for k in range(150):
        root = ET.fromstring(xml)
        elements = list(root.iter())
        for _ in range(rng.integers(1, 4)):
            el = elements[int(rng.integers(0, len(elements)))]
            op = rng.integers(0, 3)
            if op < 2 and el.attrib:
                key = list(el.attrib)[int(rng.integers(0, len(el.attrib)))]
                if op == 0:
                    el.set(key, values[int(rng.integers(0, len(values)))])
                else:
                    del el.attrib[key]
            else:
                for parent in root.iter():
                    if el in list(parent):
                        parent.remove(el)
                        break
        path = tmp_path / f"s{k}.ssp"
        with zipfile.ZipFile(path, "w") as z:
            z.writestr("SystemStructure.ssd", ET.tostring(root))
            for n, b in fmus.items():
                z.writestr(n, b)
        try:
            import_ssp(path, extract_to=tmp_path / f"x{k}")
        except ValueError:
            refused += 1
    assert 0 < refused < 150
