"""SSP import of hostile archives: every attack by a crafted archive, refused with its reason, nothing
written outside the target folder, memory bounded whatever the archive declares or holds."""

from __future__ import annotations

import io
import os
import re
import stat
import struct
import subprocess
import sys
import zipfile
import zlib
from pathlib import Path

import pytest

from cosim.runtime.ssp import MAX_BYTES, MAX_MEMBERS, import_ssp

SSD = """<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
    version="1.0" name="s">
  <ssd:System name="s"><ssd:Elements>
    <ssd:Component name="A" type="application/x-fmu-sharedlibrary" source="{source}"/>
  </ssd:Elements></ssd:System>
</ssd:SystemStructureDescription>
"""


EXTERNAL_ENTITY_MD = b"""<?xml version="1.0"?>
<!DOCTYPE m [<!ENTITY xxe SYSTEM "file:///etc/passwd">]>
<fmiModelDescription fmiVersion="2.0" modelName="&xxe;"/>
"""


def _tree(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` with its bytes (links as their target), to compare before / after."""
    out = {}
    for p in sorted(folder.rglob("*")):
        if p.is_symlink():
            out[str(p.relative_to(folder))] = b"-> " + os.readlink(p).encode()
        elif p.is_file():
            out[str(p.relative_to(folder))] = p.read_bytes()
    return out


@pytest.fixture
def sandbox(tmp_path):
    """``tmp_path/sandbox`` holding a file an attacker would like to overwrite; the import target is
    ``sandbox/target``. Yields ``(target, check)``: ``check()`` asserts that nothing outside the
    target changed."""
    box = tmp_path / "sandbox"
    box.mkdir()
    (box / "evil.fmu").write_bytes(b"original")
    (box / "outside").mkdir()
    before = _tree(box)

    def check():
        after = {k: v for k, v in _tree(box).items() if not k.startswith("target")}
        assert after == before

    yield box / "target", check


def _archive(path: Path, members, ssd_source="resources/A.fmu") -> Path:
    """A zip at ``path`` with the SSD and ``members``: ``(ZipInfo or name, bytes)`` pairs."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        if ssd_source is not None:
            zf.writestr("SystemStructure.ssd", SSD.format(source=ssd_source))
        for info, data in members:
            zf.writestr(info, data)
    return path


def _info(name: str, mode: int) -> zipfile.ZipInfo:
    info = zipfile.ZipInfo(name)
    info.create_system = 3  # Unix: the mode in the external attributes is meaningful
    info.external_attr = mode << 16
    return info


@pytest.mark.parametrize("name, reason", [
    ("../evil.fmu", "has a '..' component"),
    ("resources/../../evil.fmu", "has a '..' component"),
    ("..\\evil.fmu", "holds a backslash"),
    ("C:/evil.fmu", "is an absolute path"),
])
def test_member_names_that_leave_the_folder_are_refused(sandbox, tmp_path, name, reason):
    target, check = sandbox
    ssp = _archive(tmp_path / "slip.ssp", [(name, b"PAYLOAD")], ssd_source=name)
    with pytest.raises(ValueError, match=re.escape(f"member {name!r} {reason}")):
        import_ssp(ssp, extract_to=target)
    check()
    assert not target.exists() or _tree(target) == {}


def test_an_absolute_member_is_refused_and_not_written(sandbox, tmp_path):
    target, check = sandbox
    victim = tmp_path / "sandbox" / "outside" / "abs.fmu"
    ssp = _archive(tmp_path / "abs.ssp", [(str(victim), b"PAYLOAD")], ssd_source=str(victim))
    with pytest.raises(ValueError, match="is an absolute path; the archive is refused"):
        import_ssp(ssp, extract_to=target)
    assert not victim.exists()
    check()


def test_an_unsafe_member_refuses_the_archive_even_when_no_component_uses_it(sandbox, tmp_path):
    target, check = sandbox
    ssp = _archive(tmp_path / "side.ssp", [("resources/A.fmu", b"x"), ("../evil.fmu", b"PAYLOAD")])
    with pytest.raises(ValueError, match=r"member '\.\./evil\.fmu' has a '\.\.' component"):
        import_ssp(ssp, extract_to=target)
    check()


@pytest.mark.parametrize("mode, reason", [
    (stat.S_IFLNK | 0o777, "is a symbolic link"),
    (stat.S_IFCHR | 0o666, "is a device, FIFO or socket entry"),
    (stat.S_IFBLK | 0o666, "is a device, FIFO or socket entry"),
    (stat.S_IFIFO | 0o666, "is a device, FIFO or socket entry"),
])
def test_links_and_device_entries_are_refused(sandbox, tmp_path, mode, reason):
    target, check = sandbox
    link = str(tmp_path / "sandbox" / "evil.fmu")
    ssp = _archive(tmp_path / "link.ssp", [(_info("resources/A.fmu", mode), link.encode())])
    with pytest.raises(ValueError, match=f"member 'resources/A.fmu' {reason}"):
        import_ssp(ssp, extract_to=target)
    check()
    assert not (target / "resources").exists()


def test_a_repeated_member_name_is_refused(tmp_path):
    with pytest.warns(UserWarning, match="Duplicate name"):  # zipfile's own warning while we craft it
        ssp = _archive(tmp_path / "dup.ssp", [("resources/A.fmu", b"one"), ("resources/A.fmu", b"two")])
    with pytest.raises(ValueError, match="member 'resources/A.fmu' appears more than once"):
        import_ssp(ssp, extract_to=tmp_path / "t")


@pytest.mark.parametrize("source, reason", [
    ("/etc/passwd", "is an absolute path"),
    ("file:///etc/passwd", "is a URI"),
    ("resources/../../x.fmu", "has a '..' component"),
])
def test_a_component_source_that_leaves_the_archive_is_refused(sandbox, tmp_path, source, reason):
    target, check = sandbox
    ssp = _archive(tmp_path / "src.ssp", [("resources/A.fmu", b"x")], ssd_source=source)
    with pytest.raises(ValueError, match=f"component 'A' has source '{source}', which {reason}".replace(".", r"\.")):
        import_ssp(ssp, extract_to=target)
    check()


def test_a_link_planted_in_the_target_folder_is_not_followed(sandbox, tmp_path):
    target, check = sandbox
    target.mkdir()
    (target / "resources").symlink_to(tmp_path / "sandbox" / "outside")
    check_ = _tree(tmp_path / "sandbox" / "outside")
    ssp = _archive(tmp_path / "ok.ssp", [("resources/A.fmu", b"x")])
    with pytest.raises(ValueError, match="through the symbolic link"):
        import_ssp(ssp, extract_to=target)
    assert _tree(tmp_path / "sandbox" / "outside") == check_ == {}


def test_files_and_folders_in_the_way_are_named(tmp_path):
    ssp = _archive(tmp_path / "ok.ssp", [("resources/A.fmu", b"x")])
    (tmp_path / "t1").mkdir()
    (tmp_path / "t1" / "resources").write_text("a file")
    with pytest.raises(ValueError, match="needs the folder .*resources, which is a file"):
        import_ssp(ssp, extract_to=tmp_path / "t1")
    (tmp_path / "t2" / "resources" / "A.fmu").mkdir(parents=True)
    with pytest.raises(ValueError, match="would replace the folder .*A.fmu"):
        import_ssp(ssp, extract_to=tmp_path / "t2")
    (tmp_path / "t3").write_text("a file")
    with pytest.raises(ValueError, match="extract_to .*t3' is a file, not a folder"):
        import_ssp(ssp, extract_to=tmp_path / "t3")


def test_too_many_members_are_refused(tmp_path):
    ssp = _archive(tmp_path / "many.ssp", [(f"m{i}", b"") for i in range(MAX_MEMBERS)])
    with pytest.raises(ValueError, match=f"has {MAX_MEMBERS + 1} members; at most {MAX_MEMBERS} are accepted"):
        import_ssp(ssp, extract_to=tmp_path / "t")
    assert not (tmp_path / "t").exists()


def _zeros_ssp(path: Path, size: int, *, crc: bool = True) -> Path:
    """An SSP whose FMU member is ``size`` zero bytes (a multiple of 1 MiB), written as raw zip records
    so that a 1 GiB member costs 1 MB and no compression time: after a full flush, deflate encodes
    each MiB of zeros as the same 1 kB, so the stream is that piece repeated. ``crc=False`` leaves
    the CRC at 0 (for archives that must be refused before they are read)."""
    mib = bytes(1 << 20)
    comp = zlib.compressobj(9, zlib.DEFLATED, -15)
    piece = comp.compress(mib) + comp.flush(zlib.Z_FULL_FLUSH)
    ssd = SSD.format(source="resources/A.fmu").encode()
    checksum = 0
    if crc:
        for _ in range(size >> 20):
            checksum = zlib.crc32(mib, checksum)
    members = [("SystemStructure.ssd", 0, zlib.crc32(ssd), [ssd], len(ssd), len(ssd)),
               ("resources/A.fmu", 8, checksum, [piece] * (size >> 20) + [comp.flush()],
                len(piece) * (size >> 20) + 2, size)]
    central, offset = [], 0
    with open(path, "wb") as fh:
        for name, method, crc32, chunks, csize, usize in members:
            head = struct.pack("<IHHHHHIIIHH", 0x04034B50, 20, 0, method, 0, 0x21, crc32, csize, usize,
                               len(name), 0) + name.encode()
            central.append(struct.pack("<IHHHHHHIIIHHHHHII", 0x02014B50, 20, 20, 0, method, 0, 0x21, crc32,
                                       csize, usize, len(name), 0, 0, 0, 0, 0, offset) + name.encode())
            fh.write(head)
            for chunk in chunks:
                fh.write(chunk)
            offset += len(head) + csize
        directory = b"".join(central)
        fh.write(directory + struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, len(members), len(members),
                                         len(directory), offset, 0))
    return path


def test_a_small_archive_declaring_more_than_the_limit_is_refused_before_writing(tmp_path):
    """A 1 MB archive holding a member of 1 GiB + 1 MiB (the default limit is 1 GiB)."""
    ssp = _zeros_ssp(tmp_path / "bomb.ssp", MAX_BYTES + (1 << 20), crc=False)
    assert ssp.stat().st_size < 1.2e6
    declared = sum(i.file_size for i in zipfile.ZipFile(ssp).infolist())
    with pytest.raises(ValueError, match=f"declare {declared} uncompressed bytes; at most {MAX_BYTES} are accepted"):
        import_ssp(ssp, extract_to=tmp_path / "t")
    assert not (tmp_path / "t").exists()


def test_a_member_holding_more_than_it_declares_is_refused_and_removed(tmp_path):
    """The size fields of the local and the central header say 100 bytes; the member holds 100 kB."""
    data = bytes(range(256)) * 400
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("SystemStructure.ssd", SSD.format(source="resources/A.fmu"))
        zf.writestr("resources/A.fmu", data)
    raw = bytearray(buf.getvalue())
    size = struct.pack("<I", len(data))
    assert raw.count(size) == 2  # the uncompressed-size field of the local and of the central header
    raw = raw.replace(size, struct.pack("<I", 100))
    (tmp_path / "liar.ssp").write_bytes(raw)
    with pytest.raises(ValueError, match="member 'resources/A.fmu' (cannot be read: Bad CRC-32|holds more than)"):
        import_ssp(tmp_path / "liar.ssp", extract_to=tmp_path / "t")
    assert _tree(tmp_path / "t") == {}  # no partial file left


def test_an_fmu_inside_is_held_to_the_same_limits(tmp_path):
    inner = io.BytesIO()
    with zipfile.ZipFile(inner, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("modelDescription.xml", "<fmiModelDescription/>")
        zf.writestr("binaries/linux64/big.so", bytes(5000))
    ssp = _archive(tmp_path / "nested.ssp", [("resources/A.fmu", inner.getvalue())])
    with pytest.raises(ValueError, match=r"nested\.ssp:resources/A\.fmu': its members declare 5022 uncompressed "
                                         r"bytes; at most \d+ are accepted"):
        import_ssp(ssp, extract_to=tmp_path / "t", max_bytes=5000 + len(inner.getvalue()))
    bad = io.BytesIO()
    with zipfile.ZipFile(bad, "w") as zf:
        zf.writestr(_info("../../evil", stat.S_IFREG | 0o644), b"x")
    ssp = _archive(tmp_path / "nested2.ssp", [("resources/A.fmu", bad.getvalue())])
    with pytest.raises(ValueError, match=r"resources/A\.fmu': member '\.\./\.\./evil' has a '\.\.' component"):
        import_ssp(ssp, extract_to=tmp_path / "t2")
    with pytest.raises(ValueError, match=r"'resources/A\.fmu' is not an FMU \(not a zip file"):
        import_ssp(_archive(tmp_path / "notzip.ssp", [("resources/A.fmu", b"plain bytes")]), extract_to=tmp_path / "t3")


def _fmu_bytes(members: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return buf.getvalue()


@pytest.mark.parametrize("members, message", [
    ({"binaries/linux64/x.so": b"x"}, r"is not an FMU \(no modelDescription\.xml\)"),
    ({"modelDescription.xml": EXTERNAL_ENTITY_MD}, r"A\.fmu:modelDescription\.xml: refused XML \(DTDForbidden"),
    ({"modelDescription.xml": b"<fmiModelDescription>" + b" " * 3000 + b"</fmiModelDescription>"},
     r"modelDescription\.xml declares 3043 bytes; at most 2000 are accepted"),
])
def test_an_fmu_model_description_is_checked_before_the_fmu_is_loaded(tmp_path, members, message):
    """The FMU loader (fmpy, lxml) parses modelDescription.xml whole: it is first held to the XML limit and
    parsed by defusedxml, so an entity or a DTD there is refused too."""
    ssp = _archive(tmp_path / "md.ssp", [("resources/A.fmu", _fmu_bytes(members))])
    with pytest.raises(ValueError, match=message):
        import_ssp(ssp, extract_to=tmp_path / "t", max_xml_bytes=2000)


MEMORY_SCRIPT = """
import resource, sys, zipfile
from cosim.runtime.ssp import import_ssp
size = int(sys.argv[2])
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
try:
    import_ssp(sys.argv[1], extract_to=sys.argv[3], max_bytes=2 * size)
except ValueError as exc:
    print("ERROR", exc)
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print("GROWTH_KIB", after - before)
"""


def test_memory_stays_bounded_while_a_large_member_is_extracted(tmp_path):
    """A 128 MiB member (a 0.1 MB archive) is streamed to disk: the peak resident memory of the
    importing process grows by far less than the member (reading it whole would cost twice its size)."""
    size = 128 << 20
    ssp = _zeros_ssp(tmp_path / "big.ssp", size)
    proc = subprocess.run([sys.executable, "-c", MEMORY_SCRIPT, str(ssp), str(size), str(tmp_path / "t")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    # the whole member was read and written (then refused: zeros are not an FMU)
    assert "is not an FMU" in proc.stdout, proc.stdout
    growth = int(proc.stdout.split("GROWTH_KIB")[1]) * 1024
    assert growth < 32 << 20, f"peak memory grew by {growth / 2**20:.1f} MiB while extracting {size >> 20} MiB"


BILLION_LAUGHS = """<?xml version="1.0"?>
<!DOCTYPE lolz [<!ENTITY lol "lol"><!ENTITY lol2 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">
<!ENTITY lol3 "&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;">]>
<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
    version="1.0" name="&lol3;"><ssd:System name="s"/></ssd:SystemStructureDescription>
"""
EXTERNAL_ENTITY = """<?xml version="1.0"?>
<!DOCTYPE ssd [<!ENTITY xxe SYSTEM "file:///etc/passwd">]>
<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
    version="1.0" name="&xxe;"><ssd:System name="s"/></ssd:SystemStructureDescription>
"""
DTD_ONLY = """<?xml version="1.0"?>
<!DOCTYPE ssd SYSTEM "http://example.invalid/ssd.dtd">
<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
    version="1.0" name="s"><ssd:System name="s"/></ssd:SystemStructureDescription>
"""


@pytest.mark.parametrize("xml", [BILLION_LAUGHS, EXTERNAL_ENTITY, DTD_ONLY], ids=["expansion", "external", "dtd"])
def test_xml_entities_and_dtds_are_refused(tmp_path, xml):
    ssp = tmp_path / "x.ssp"
    with zipfile.ZipFile(ssp, "w") as zf:
        zf.writestr("SystemStructure.ssd", xml)
    with pytest.raises(ValueError, match=r"SystemStructure\.ssd: refused XML \(DTDForbidden"):
        import_ssp(ssp, extract_to=tmp_path / "t")


def test_malformed_and_oversized_ssd_get_one_line_errors(tmp_path):
    with zipfile.ZipFile(tmp_path / "m.ssp", "w") as zf:
        zf.writestr("SystemStructure.ssd", "<ssd:System")
    with pytest.raises(ValueError, match=r"SystemStructure\.ssd: not well-formed XML"):
        import_ssp(tmp_path / "m.ssp", extract_to=tmp_path / "t")
    with zipfile.ZipFile(tmp_path / "big.ssp", "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("SystemStructure.ssd", SSD.format(source="x") + " " * 2000)
    with pytest.raises(ValueError, match=r"SystemStructure\.ssd declares \d+ bytes; at most 1000 are accepted"):
        import_ssp(tmp_path / "big.ssp", extract_to=tmp_path / "t", max_xml_bytes=1000)
    with zipfile.ZipFile(tmp_path / "root.ssp", "w") as zf:
        zf.writestr("SystemStructure.ssd", "<html/>")
    with pytest.raises(ValueError, match="is not an SSP 1.0 SystemStructureDescription"):
        import_ssp(tmp_path / "root.ssp", extract_to=tmp_path / "t")


def test_a_bad_number_names_the_attribute(tmp_path):
    xml = SSD.format(source="resources/A.fmu").replace(
        "</ssd:System>", '</ssd:System><ssd:DefaultExperiment startTime="soon"/>')
    with zipfile.ZipFile(tmp_path / "n.ssp", "w") as zf:
        zf.writestr("SystemStructure.ssd", xml[:xml.index("<ssd:Elements>")] + xml[xml.index("</ssd:Elements>") + 15:])
    with pytest.raises(ValueError, match="ssd:DefaultExperiment: startTime='soon' is not a valid float"):
        import_ssp(tmp_path / "n.ssp", extract_to=tmp_path / "t")


def test_the_failed_imports_above_left_no_temporary_folder(tmp_path, monkeypatch):
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    ssp = _archive(tmp_path / "slip.ssp", [("resources/A.fmu", b"plain bytes")])
    with pytest.raises(ValueError, match="is not an FMU"):
        import_ssp(ssp)
    assert not list(tmp_path.glob("cosim_ssp_*"))

