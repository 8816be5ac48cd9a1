#!/usr/bin/env python3
"""Run a command on a real SocketCAN ``vcan0``, even on a host whose kernel has no CAN.

    python tools/vcan_guest.py fetch            # install / fetch what is needed, nothing else
    python tools/vcan_guest.py run -- CMD...    # run CMD (in the repository) with a vcan0

On a host whose kernel has SocketCAN (``socket(AF_CAN, SOCK_RAW, CAN_RAW)`` works and vcan0
exists or can be created), ``run`` creates/brings up vcan0 and runs CMD directly, without QEMU.

Otherwise ``run`` boots Debian's generic kernel under QEMU software emulation (TCG; KVM does
not work on the CI machine), with an initramfs whose /init (tools/vcan/init.sh) loads the CAN,
vcan and 9p modules with insmod, mounts the host's ``/`` read-only and the repository
read-write over 9p (the repository at its own host path, so its ``.venv`` works unchanged),
creates vcan0, chroots into the host root and runs CMD in the repository with the repository's
``.venv/bin`` first on PATH. It boots the kernel uncompressed (PVH entry point, the ELF cached
next to vmlinuz): the kernel's own XZ decompressor under emulation costs 6-15 s per boot. The
rest of the host is read-only in the guest, except each ``--share DIR`` (read-write over 9p, at
its own path): that is where a guest command leaves files for the host (on a CAN host, without
QEMU, ``--share`` changes nothing). The guest writes CMD's output and exit code into a per-run
results folder shared over 9p; QEMU exits 0 whatever happened, so the host reads that exit code
and exits with it, or with 125 (124 on timeout) and a clear message when the guest never wrote
one (kernel panic, setup failure, timeout).

Environment variables named ``ODONETD_*`` are passed into the guest; the guest command also
gets ``ODONETD_VCAN_GUEST=1`` (inside QEMU) and ``ODONETD_VCAN_REQUIRE=1`` (tests on vcan0 must
fail, not skip, when vcan0 is missing).

What is fetched (Debian packages, as root, once; cached in
``${XDG_CACHE_HOME:-$HOME/.cache}/odonetd-vcan/``): ``qemu-system-x86`` is installed with
``--no-install-recommends`` if ``qemu-system-x86_64`` is missing; the generic kernel package
that ``linux-image-amd64`` depends on and ``busybox-static`` are ``apt-get download``-ed and
only vmlinuz, the needed ``.ko`` files and busybox are kept.  ``apt-get update`` runs once, only
when something has to be fetched.  Stdlib only: run it with any Python >= 3.11.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import gzip
import json
import lzma
import os
import re
import shlex
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tarfile
import tempfile
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
INIT_SCRIPT = REPO / "tools" / "vcan" / "init.sh"

EXIT_NO_RESULT = 125  # the guest never wrote an exit code (panic, setup failure, QEMU error)
EXIT_TIMEOUT = 124  # the whole boot ran past --timeout
EXIT_CANNOT_PREPARE = 3  # QEMU / kernel could not be installed or fetched

# Modules the guest needs; their dependencies are found from each module's .modinfo. The
# virtio disk and ext4 (with the crc32c its metadata checksums and journal use, which ext4 asks
# the crypto API for at mount: no "depends=" names it) are for odonetlab/faults/vm_power_cut.py.
ROOT_MODULES = ("vcan", "can_raw", "virtio_pci", "9pnet_virtio", "9p", "virtio_blk", "crc32c_generic", "ext4")
# Paths (below lib/modules/<release>/kernel/) whose modules are read from the kernel package.
MODULE_DIRS = (
    "drivers/net/can/", "net/can/", "drivers/virtio/", "fs/netfs/", "fs/fscache/",
    "net/9p/", "fs/9p/", "lib/", "drivers/block/virtio_blk", "fs/ext4/", "fs/jbd2/",
    "fs/mbcache", "crypto/",
)
MANIFEST_FORMAT = 1
APT_ENV = {"DEBIAN_FRONTEND": "noninteractive"}
APT_LOCK = ["-o", "DPkg::Lock::Timeout=300"]
QEMU = "qemu-system-x86_64"
GUEST_PATH = "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"


class PrepareError(RuntimeError):
    """QEMU, the kernel or busybox could not be installed or fetched."""


def log(msg: str) -> None:
    print(f"vcan-guest: {msg}", file=sys.stderr, flush=True)


def cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "odonetd-vcan"


# --------------------------------------------------------------------------------------------
# Does this host have SocketCAN itself?


def host_af_can_error() -> str | None:
    """None if this kernel can open a raw CAN socket, else why not."""
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no socket.AF_CAN"
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as exc:
        return f"socket(AF_CAN, SOCK_RAW, CAN_RAW) failed: {exc}"
    return None


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=False)


def host_vcan_setup(channel: str = "vcan0") -> tuple[bool, str]:
    """Make `channel` exist and be up on this host. Returns (ok, message)."""
    err = host_af_can_error()
    if err:
        return False, err
    if shutil.which("ip") is None:
        return False, "no `ip` command (iproute2) on this host"
    if not Path(f"/sys/class/net/{channel}").exists():
        res = _ip("link", "add", "dev", channel, "type", "vcan")
        if res.returncode != 0:
            return False, f"`ip link add dev {channel} type vcan` failed: {res.stderr.strip()}"
    flags = int(Path(f"/sys/class/net/{channel}/flags").read_text(), 16)
    if not flags & 0x1:  # IFF_UP
        res = _ip("link", "set", channel, "up")
        if res.returncode != 0:
            return False, f"`ip link set {channel} up` failed: {res.stderr.strip()}"
    return True, f"{channel} is up on this host"


# --------------------------------------------------------------------------------------------
# Fetching: QEMU, kernel, busybox


@dataclass(frozen=True)
class GuestFiles:
    """What a guest boot needs, all in the cache."""

    vmlinuz: Path
    modules: tuple[Path, ...]  # in load order
    busybox: Path
    kernel_package: str
    kernel_release: str


class Apt:
    """apt-get with `apt-get update` run at most once per process."""

    def __init__(self) -> None:
        self.updated = False

    def _run(self, args: list[str], cwd: Path | None = None) -> subprocess.CompletedProcess:
        env = {**os.environ, **APT_ENV}
        return subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, check=False)

    def check_usable(self) -> None:
        if shutil.which("apt-get") is None:
            raise PrepareError("apt-get not found: this is not a Debian-like host; install "
                               "qemu-system-x86 and provide the kernel by hand")
        if os.geteuid() != 0:
            raise PrepareError("not root: cannot run apt-get (run `python tools/vcan_guest.py "
                               "fetch` as root once, or install qemu-system-x86 yourself)")

    def update(self) -> None:
        if self.updated:
            return
        self.check_usable()
        t0 = time.monotonic()
        res = self._run(["apt-get", *APT_LOCK, "update"])
        if res.returncode != 0:
            raise PrepareError(f"apt-get update failed (exit {res.returncode}):\n{res.stderr[-2000:]}")
        self.updated = True
        log(f"apt-get update: {time.monotonic() - t0:.1f} s")

    def install(self, *pkgs: str) -> None:
        self.update()
        t0 = time.monotonic()
        res = self._run(["apt-get", *APT_LOCK, "install", "-y", "--no-install-recommends", *pkgs])
        if res.returncode != 0:
            raise PrepareError(f"apt-get install {' '.join(pkgs)} failed (exit {res.returncode}):\n"
                               f"{res.stdout[-1500:]}\n{res.stderr[-1500:]}")
        log(f"apt-get install {' '.join(pkgs)}: {time.monotonic() - t0:.1f} s")

    def kernel_package(self) -> str:
        self.update()
        res = self._run(["apt-cache", "depends", "linux-image-amd64"])
        m = re.search(r"^\s*\|?Depends:\s*(linux-image-[0-9][^\s<>]*)\s*$", res.stdout, re.M)
        if res.returncode != 0 or not m:
            raise PrepareError("cannot resolve the generic kernel package: `apt-cache depends "
                               f"linux-image-amd64` gave (exit {res.returncode}):\n{res.stdout}{res.stderr}")
        return m.group(1)

    def download(self, pkg: str, dest: Path) -> Path:
        self.update()
        t0 = time.monotonic()
        dest.mkdir(parents=True, exist_ok=True)
        os.chmod(dest, 0o755)
        res = self._run(["apt-get", "download", pkg], cwd=dest)
        debs = sorted(dest.glob(f"{pkg}_*.deb"))
        if res.returncode != 0 or not debs:
            raise PrepareError(f"apt-get download {pkg} failed (exit {res.returncode}):\n{res.stderr[-2000:]}")
        log(f"apt-get download {pkg}: {debs[-1].stat().st_size / 1e6:.1f} MB in "
            f"{time.monotonic() - t0:.1f} s")
        return debs[-1]


def ensure_qemu(apt: Apt) -> str:
    path = shutil.which(QEMU)
    if path:
        return path
    log(f"{QEMU} not found: installing qemu-system-x86")
    apt.install("qemu-system-x86")
    path = shutil.which(QEMU)
    if not path:
        raise PrepareError(f"qemu-system-x86 installed but {QEMU} still not on PATH")
    return path


def _deb_members(deb: Path):
    """Yield (name without leading './', TarInfo, tar) for each member of a .deb's data."""
    proc = subprocess.Popen(["dpkg-deb", "--fsys-tarfile", str(deb)], stdout=subprocess.PIPE)
    assert proc.stdout is not None
    try:
        with tarfile.open(fileobj=proc.stdout, mode="r|") as tar:
            for info in tar:
                yield info.name.removeprefix("./"), info, tar
    finally:
        proc.stdout.close()
        proc.wait()
    if proc.returncode != 0:
        raise PrepareError(f"dpkg-deb --fsys-tarfile {deb} failed (exit {proc.returncode})")


def _decompress_module(name: str, blob: bytes) -> bytes:
    if name.endswith(".ko"):
        return blob
    if name.endswith(".ko.xz"):
        return lzma.decompress(blob)
    if name.endswith(".ko.gz"):
        return gzip.decompress(blob)
    if name.endswith(".ko.zst"):
        zstd = shutil.which("zstd")
        if not zstd:
            raise PrepareError(f"module {name} is zstd-compressed and no `zstd` is installed")
        return subprocess.run([zstd, "-dc"], input=blob, capture_output=True, check=True).stdout
    raise PrepareError(f"unexpected module file name {name}")


def modinfo(blob: bytes, what: str = "module") -> dict[str, list[str]]:
    """Parse the .modinfo section of an ELF64 little-endian kernel module."""
    if blob[:4] != b"\x7fELF" or blob[4] != 2 or blob[5] != 1:
        raise PrepareError(f"{what}: not an ELF64 little-endian file")
    e_shoff = struct.unpack_from("<Q", blob, 0x28)[0]
    e_shentsize, e_shnum, e_shstrndx = struct.unpack_from("<HHH", blob, 0x3A)

    def section(i: int) -> tuple[int, int, int]:
        name, _type, _flags, _addr, offset, size = struct.unpack_from(
            "<IIQQQQ", blob, e_shoff + i * e_shentsize)
        return name, offset, size

    _, str_off, str_size = section(e_shstrndx)
    names = blob[str_off:str_off + str_size]
    for i in range(e_shnum):
        name_off, off, size = section(i)
        if names[name_off:names.index(b"\0", name_off)] == b".modinfo":
            info: dict[str, list[str]] = {}
            for item in blob[off:off + size].split(b"\0"):
                if b"=" in item:
                    key, _, value = item.decode("utf-8", "replace").partition("=")
                    info.setdefault(key, []).append(value)
            return info
    raise PrepareError(f"{what}: no .modinfo section")


def _norm(mod: str) -> str:
    return mod.replace("-", "_")


def module_load_order(infos: dict[str, dict[str, list[str]]], builtin: set[str],
                      roots: tuple[str, ...] = ROOT_MODULES) -> list[str]:
    """Dependencies first (depth-first over each module's "depends=" field)."""
    order: list[str] = []
    state: dict[str, str] = {}

    def visit(mod: str, chain: tuple[str, ...]) -> None:
        if mod in builtin or state.get(mod) == "done":
            return
        if state.get(mod) == "active":
            raise PrepareError(f"module dependency cycle: {' -> '.join(chain + (mod,))}")
        if mod not in infos:
            raise PrepareError(f"module {mod} (needed by {' -> '.join(chain) or 'the guest'}) is "
                               f"neither built in nor found under {MODULE_DIRS} of the kernel package")
        state[mod] = "active"
        for dep in ",".join(infos[mod].get("depends", [""])).split(","):
            if dep:
                visit(_norm(dep), chain + (mod,))
        state[mod] = "done"
        order.append(mod)

    for root in roots:
        visit(_norm(root), ())
    return order


def _fetch_kernel(apt: Apt, work: Path, out: Path) -> dict:
    pkg = apt.kernel_package()
    deb = apt.download(pkg, work)
    t0 = time.monotonic()
    mod_re = re.compile(r"^(?:usr/)?lib/modules/([^/]+)/(.+)$")
    vmlinuz: bytes | None = None
    release = None
    blobs: dict[str, bytes] = {}
    infos: dict[str, dict[str, list[str]]] = {}
    builtin: set[str] = set()
    for name, info, tar in _deb_members(deb):
        if not info.isfile():
            continue
        if re.fullmatch(r"boot/vmlinuz-.+", name):
            vmlinuz = tar.extractfile(info).read()
            release = name.removeprefix("boot/vmlinuz-")
            continue
        m = mod_re.match(name)
        if not m:
            continue
        rel = m.group(2)
        if rel == "modules.builtin":
            builtin = {_norm(Path(line.strip()).name.split(".ko")[0])
                       for line in tar.extractfile(info).read().decode().splitlines() if line.strip()}
        elif rel.startswith("kernel/") and any(rel.removeprefix("kernel/").startswith(d) for d in MODULE_DIRS) \
                and re.search(r"\.ko(\.xz|\.gz|\.zst)?$", rel):
            blob = _decompress_module(rel, tar.extractfile(info).read())
            minfo = modinfo(blob, rel)
            modname = _norm(minfo.get("name", [Path(rel).name.split(".ko")[0]])[0])
            blobs[modname], infos[modname] = blob, minfo
    if vmlinuz is None or release is None:
        raise PrepareError(f"{deb.name} has no boot/vmlinuz-*")
    order = module_load_order(infos, builtin)
    (out / "modules").mkdir(parents=True)
    (out / "vmlinuz").write_bytes(vmlinuz)
    for mod in order:
        (out / "modules" / f"{mod}.ko").write_bytes(blobs[mod])
    log(f"unpacked {deb.name}: vmlinuz-{release} and {len(order)} modules "
        f"({', '.join(order)}) in {time.monotonic() - t0:.1f} s")
    return {"kernel_package": pkg, "kernel_deb": deb.name, "kernel_release": release,
            "modules": order, "builtin": sorted(_norm(m) for m in ROOT_MODULES if _norm(m) in builtin)}


def _fetch_busybox(apt: Apt, work: Path, out: Path) -> dict:
    deb = apt.download("busybox-static", work)
    found = False
    for name, info, tar in _deb_members(deb):  # read to the end: dpkg-deb must not see EPIPE
        if name in ("bin/busybox", "usr/bin/busybox") and info.isfile():
            (out / "busybox").write_bytes(tar.extractfile(info).read())
            os.chmod(out / "busybox", 0o755)
            found = True
    if not found:
        raise PrepareError(f"{deb.name} has no bin/busybox")
    return {"busybox_deb": deb.name}


def _cached(cache: Path) -> GuestFiles | None:
    try:
        man = json.loads((cache / "guest" / "manifest.json").read_text())
    except (OSError, ValueError):
        return None
    if man.get("format") != MANIFEST_FORMAT:
        return None
    if not {_norm(m) for m in ROOT_MODULES} <= set(man.get("modules", [])) | set(man.get("builtin", [])):
        return None  # fetched for a smaller module set: fetch again
    g = cache / "guest"
    files = GuestFiles(vmlinuz=g / "vmlinuz",
                       modules=tuple(g / "modules" / f"{m}.ko" for m in man["modules"]),
                       busybox=g / "busybox", kernel_package=man["kernel_package"],
                       kernel_release=man["kernel_release"])
    if all(p.is_file() for p in (files.vmlinuz, files.busybox, *files.modules)):
        return files
    return None


@contextlib.contextmanager
def _locked(cache: Path):
    cache.mkdir(parents=True, exist_ok=True)
    with open(cache / ".lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        yield


# --------------------------------------------------------------------------------------------
# PVH boot: the kernel's XZ decompressor runs emulated (TCG) before the kernel even starts its
# clock and costs 6-15 s per boot on the CI machine; QEMU can load the uncompressed vmlinux ELF
# directly when it carries a PVH entry point (Xen ELF note 18, XEN_ELFNOTE_PHYS32_ENTRY), as
# Debian's kernels do. Measured here: 4.5-8 s instead of 13.7-19 s to run `true`.

PVH_NOTE_TYPE = 18


def elf_has_pvh_note(blob: bytes) -> bool:
    """True if this ELF64 LE file has a PT_NOTE with a "Xen" note of type 18."""
    if blob[:4] != b"\x7fELF" or blob[4] != 2 or blob[5] != 1:
        return False
    e_phoff = struct.unpack_from("<Q", blob, 0x20)[0]
    e_phentsize, e_phnum = struct.unpack_from("<HH", blob, 0x36)
    for i in range(e_phnum):
        p_type, _flags, p_offset, _va, _pa, p_filesz = struct.unpack_from("<IIQQQQ", blob, e_phoff + i * e_phentsize)
        if p_type != 4:  # PT_NOTE
            continue
        off, end = p_offset, p_offset + p_filesz
        while off + 12 <= end:
            namesz, descsz, ntype = struct.unpack_from("<III", blob, off)
            name = blob[off + 12:off + 12 + namesz].rstrip(b"\0")
            if name == b"Xen" and ntype == PVH_NOTE_TYPE:
                return True
            off += 12 + (namesz + 3) // 4 * 4 + (descsz + 3) // 4 * 4
    return False


def extract_vmlinux(bzimage: bytes) -> bytes | None:
    """The uncompressed kernel ELF inside a bzImage (XZ or gzip payload), or None."""
    i = bzimage.find(b"\xfd7zXZ\x00")
    if i >= 0:
        try:
            out = lzma.LZMADecompressor(format=lzma.FORMAT_XZ).decompress(bzimage[i:])
            if out[:4] == b"\x7fELF":
                return out
        except lzma.LZMAError:
            pass
    i = bzimage.find(b"\x1f\x8b\x08\x00")
    while i >= 0:
        try:
            out = zlib.decompressobj(16 + zlib.MAX_WBITS).decompress(bzimage[i:])
            if out[:4] == b"\x7fELF":
                return out
        except zlib.error:
            pass
        i = bzimage.find(b"\x1f\x8b\x08\x00", i + 1)
    return None


def pvh_kernel(files: GuestFiles) -> tuple[Path | None, str]:
    """The cached PVH-bootable vmlinux next to vmlinuz (made once), or None and why not."""
    g = files.vmlinuz.parent
    elf, none = g / "vmlinux.pvh", g / "vmlinux.none"
    if elf.is_file():
        return elf, "cached"
    if none.is_file():
        return None, none.read_text().strip()
    t0 = time.monotonic()
    blob = extract_vmlinux(files.vmlinuz.read_bytes())
    if blob is None:
        why = "no XZ/gzip-compressed ELF found in vmlinuz"
    elif not elf_has_pvh_note(blob):
        why = "the kernel has no PVH entry note"
    else:
        tmp = elf.with_suffix(".tmp")
        tmp.write_bytes(blob)
        os.replace(tmp, elf)
        log(f"uncompressed vmlinuz for PVH boot: {len(blob) / 1e6:.0f} MB in {time.monotonic() - t0:.1f} s")
        return elf, "made"
    none.write_text(why + "\n")
    return None, why


def prepare(refresh: bool = False) -> tuple[str, GuestFiles]:
    """Install QEMU and fetch kernel + busybox into the cache if needed."""
    cache = cache_dir()
    apt = Apt()
    with _locked(cache):
        files = None if refresh else _cached(cache)
        qemu = shutil.which(QEMU)
        if files and qemu:
            log(f"using cached guest files in {cache} ({files.kernel_package}, "
                f"{files.kernel_release}); {qemu}")
            return qemu, files
        t0 = time.monotonic()
        qemu = ensure_qemu(apt)
        if files is None:
            work = Path(tempfile.mkdtemp(prefix="fetch-", dir=cache))
            try:
                new = work / "guest"
                new.mkdir()
                man = {"format": MANIFEST_FORMAT}
                man.update(_fetch_kernel(apt, work / "debs", new))
                man.update(_fetch_busybox(apt, work / "debs", new))
                (new / "manifest.json").write_text(json.dumps(man, indent=1) + "\n")
                old = cache / "guest"
                if old.exists():
                    shutil.rmtree(old)
                new.rename(old)
            finally:
                shutil.rmtree(work, ignore_errors=True)
            files = _cached(cache)
            assert files is not None
        log(f"prepared in {time.monotonic() - t0:.1f} s; cache: {cache}")
        return qemu, files


def cannot_prepare_reason() -> str | None:
    """None if `run` can work here (CAN host, QEMU present, or installable), else why not."""
    if host_af_can_error() is None:
        return None
    if shutil.which(QEMU):
        return None
    try:
        Apt().check_usable()
    except PrepareError as exc:
        return f"{QEMU} is missing and cannot be installed: {exc}"
    return None


# --------------------------------------------------------------------------------------------
# The initramfs (newc cpio written here: the host has no cpio, and this needs no mknod)


def _cpio_newc(entries: list[tuple[str, int, bytes, tuple[int, int]]]) -> bytes:
    out = bytearray()

    def add(ino: int, name: str, mode: int, data: bytes, rdev: tuple[int, int] = (0, 0)) -> None:
        nameb = name.encode() + b"\0"
        fields = (ino, mode, 0, 0, 1, 0, len(data), 0, 0, rdev[0], rdev[1], len(nameb), 0)
        out.extend(b"070701" + b"".join(b"%08X" % f for f in fields) + nameb)
        out.extend(b"\0" * (-len(out) % 4))
        out.extend(data)
        out.extend(b"\0" * (-len(out) % 4))

    for ino, (name, mode, data, rdev) in enumerate(entries, start=1):
        add(ino, name, mode, data, rdev)
    add(0, "TRAILER!!!", 0, b"")
    return bytes(out)


def build_initramfs(files: GuestFiles, dest: Path) -> None:
    d, f, link, chr_ = 0o040755, 0o100755, 0o120777, 0o020600
    entries: list[tuple[str, int, bytes, tuple[int, int]]] = [
        (name, d, b"", (0, 0)) for name in
        ("bin", "dev", "proc", "sys", "tmp", "results", "host", "lib", "lib/modules")]
    entries += [
        ("dev/console", chr_, b"", (5, 1)),
        ("bin/busybox", f, files.busybox.read_bytes(), (0, 0)),
        ("bin/sh", link, b"busybox", (0, 0)),
        ("init", f, INIT_SCRIPT.read_bytes(), (0, 0)),
        ("modules.order", 0o100644, "".join(f"{p.stem}\n" for p in files.modules).encode(), (0, 0)),
    ]
    entries += [(f"lib/modules/{p.name}", 0o100644, p.read_bytes(), (0, 0)) for p in files.modules]
    dest.write_bytes(_cpio_newc(entries))


# --------------------------------------------------------------------------------------------
# Running


def guest_env(in_qemu: bool) -> dict[str, str]:
    venv = REPO / ".venv"
    env = {k: v for k, v in os.environ.items() if k.startswith("ODONETD_")}
    env.update({
        "PATH": f"{venv / 'bin'}:{GUEST_PATH}",
        "VIRTUAL_ENV": str(venv),
        "LANG": "C.UTF-8",
        "PYTHONDONTWRITEBYTECODE": "1",
        "ODONETD_VCAN_REQUIRE": "1",
    })
    if in_qemu:
        env.update({"HOME": "/run/vcan-home", "TMPDIR": "/run/vcan-tmp",
                    "ODONETD_VCAN_GUEST": "1"})
        for key in ("CI", "TERM"):
            if key in os.environ:
                env[key] = os.environ[key]
    return env


def _virtfs(path: Path, tag: str, readonly: bool) -> list[str]:
    opts = [f"local,path={str(path).replace(',', ',,')}", f"mount_tag={tag}",
            "security_model=none", "multidevs=remap"]
    if readonly:
        opts.append("readonly=on")
    return ["-virtfs", ",".join(opts)]


def _tail(path: Path, lines: int) -> str:
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return "(none)"
    return "\n".join(text.splitlines()[-lines:]) or "(empty)"


@dataclass
class GuestBoot:
    """One prepared guest boot: QEMU's argv and the run folder (results shared over 9p)."""

    argv: list[str]
    work: Path
    results: Path
    console: Path
    qemu_err: Path
    kernel: Path
    files: GuestFiles
    prepare_s: float

    def rc(self) -> int | None:
        """The guest command's exit code, or None when the guest never wrote one."""
        rc_file = self.results / "rc"
        if rc_file.is_file() and rc_file.read_text().strip().lstrip("-").isdigit():
            return int(rc_file.read_text())
        return None

    def describe_failure(self) -> str:
        """The setup error, the console's and QEMU's last lines (for a boot that wrote no rc)."""
        setup = self.results / "setup-error"
        text = f"guest setup failed: {setup.read_text().strip()}\n" if setup.is_file() else ""
        return (f"{text}--- guest console (last 60 lines) ---\n{_tail(self.console, 60)}\n"
                f"--- QEMU stderr ---\n{_tail(self.qemu_err, 30)}")

    def cleanup(self) -> None:
        shutil.rmtree(self.work, ignore_errors=True)


def prepare_boot(cmd: list[str], memory_mib: int = 2048, smp: int = 1, shares: tuple[Path, ...] = (),
                 pvh: bool = True, refresh: bool = False, extra_args: tuple[str, ...] = (),
                 cpu: str = "max", kernel_args: str = "", units: dict[str, str] | None = None,
                 systemd_unit: str | None = None) -> GuestBoot:
    """Fetch what is missing, write the initramfs and the guest's command into a new run folder
    and return QEMU's argv (``extra_args`` appended: a disk, a monitor). Raises PrepareError.

    With ``systemd_unit``, the guest's PID 1 becomes the host root's systemd started on that
    unit (``units``: file name -> text, put in the guest's /run/systemd/system; ``cmd`` is not
    run): a unit must write ``/run/vm-results/rc`` and power the guest off."""
    t0 = time.monotonic()
    qemu, files = prepare(refresh)
    kernel = files.vmlinuz
    if pvh:
        with _locked(cache_dir()):
            elf, why = pvh_kernel(files)
        if elf is not None:
            kernel = elf
        else:
            log(f"booting the compressed vmlinuz (slower): {why}")
    if not (REPO / ".venv" / "bin" / "python").exists():
        log(f"warning: no {REPO / '.venv/bin/python'}; the guest PATH falls back to the host's python")
    work = Path(tempfile.mkdtemp(prefix="odonetd-vcan-run-"))
    results = work / "results"
    results.mkdir()
    initrd = work / "initramfs.cpio"
    build_initramfs(files, initrd)
    env_lines = "".join(f"export {k}={shlex.quote(v)}\n" for k, v in guest_env(True).items())
    (results / "cmd.sh").write_text(
        "# written by tools/vcan_guest.py; run by /bin/sh in the host root (chroot)\n"
        f"{env_lines}cd {shlex.quote(str(REPO))} || exit 126\n"
        f"exec {shlex.join(cmd)}\n")
    share_lines = "".join(f"SHARE_{i}={shlex.quote(str(p))}\n" for i, p in enumerate(shares))
    init_lines = ""
    if systemd_unit is not None:
        (results / "units").mkdir()
        for name, text in (units or {}).items():
            (results / "units" / name).parent.mkdir(parents=True, exist_ok=True)
            (results / "units" / name).write_text(text)
        init_lines = f"GUEST_INIT=systemd\nSYSTEMD_UNIT={shlex.quote(systemd_unit)}\nP9_ACCESS=any\n"
    (results / "guest.conf").write_text(
        f"REPO={shlex.quote(str(REPO))}\nHOST_CACHE=loose\nREPO_CACHE=none\n"
        f"NSHARES={len(shares)}\n{share_lines}{init_lines}")
    console = work / "console.log"
    argv = [
        qemu, "-machine", "q35,accel=tcg", "-cpu", cpu, "-m", str(memory_mib),
        "-smp", str(smp), "-nographic", "-nodefaults", "-no-reboot", "-monitor", "none",
        "-serial", f"file:{console}",
        "-kernel", str(kernel), "-initrd", str(initrd),
        "-append", f"console=ttyS0 panic=-1 quiet loglevel=4 rdinit=/init {kernel_args}".strip(),
        *_virtfs(results, "results", False), *_virtfs(Path("/"), "hostroot", True),
        *_virtfs(REPO, "repo", False),
        *[a for i, p in enumerate(shares) for a in _virtfs(p, f"share{i}", False)],
        *extra_args,
    ]
    return GuestBoot(argv, work, results, console, work / "qemu.stderr", kernel, files, time.monotonic() - t0)


def run_in_qemu(cmd: list[str], timeout_s: float, memory_mib: int, smp: int,
                keep: bool, refresh: bool, shares: tuple[Path, ...] = (), pvh: bool = True) -> int:
    t_all = time.monotonic()
    try:
        boot = prepare_boot(cmd, memory_mib, smp, shares, pvh, refresh)
    except PrepareError as exc:
        log(f"ERROR: {exc}")
        return EXIT_CANNOT_PREPARE
    results = boot.results
    try:
        log(f"booting {boot.files.kernel_release} "
            f"({'PVH vmlinux' if boot.kernel != boot.files.vmlinuz else 'vmlinuz'}) "
            f"under QEMU TCG ({smp} vCPU, {memory_mib} MiB); "
            f"command: {shlex.join(cmd)}")
        t_boot = time.monotonic()
        out_path = results / "output"
        printed = 0
        timed_out = False
        with open(boot.qemu_err, "wb") as err_fh:
            proc = subprocess.Popen(boot.argv, stdin=subprocess.DEVNULL, stdout=err_fh, stderr=err_fh)
            try:
                while True:
                    try:
                        proc.wait(timeout=0.5)
                        done = True
                    except subprocess.TimeoutExpired:
                        done = False
                    printed = _print_new(out_path, printed)
                    if done:
                        break
                    if time.monotonic() - t_boot > timeout_s:
                        timed_out = True
                        proc.kill()
                        proc.wait()
                        break
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
        printed = _print_new(out_path, printed)
        wall = time.monotonic() - t_boot
        rc = boot.rc()
        if rc is not None:
            timing = ""
            with contextlib.suppress(OSError, ValueError):
                t_start = float((results / "t_start").read_text())
                t_end = float((results / "t_end").read_text())
                timing = f" (guest uptime at command start {t_start:.1f} s, command {t_end - t_start:.1f} s)"
            log(f"guest command exited with {rc}{timing}; QEMU wall {wall:.1f} s, prepare "
                f"{boot.prepare_s:.1f} s, total {time.monotonic() - t_all:.1f} s")
            return rc
        why = (f"timed out after {timeout_s:.0f} s" if timed_out
               else f"QEMU exited with {proc.returncode} after {wall:.1f} s")
        log(f"ERROR: the guest never wrote a result ({why}).")
        log(boot.describe_failure())
        return EXIT_TIMEOUT if timed_out else EXIT_NO_RESULT
    finally:
        if keep:
            log(f"kept run folder {boot.work}")
        else:
            boot.cleanup()


def _print_new(path: Path, printed: int) -> int:
    try:
        with open(path, "rb") as fh:
            fh.seek(printed)
            data = fh.read()
    except OSError:
        return printed
    if data:
        sys.stdout.buffer.write(data)
        sys.stdout.flush()
    return printed + len(data)


def run_on_host(cmd: list[str], message: str) -> int:
    log(f"this kernel has SocketCAN ({message}): running directly on the host's vcan0, without QEMU")
    env = {**os.environ, **guest_env(False)}
    env["PATH"] = f"{REPO / '.venv' / 'bin'}:{os.environ.get('PATH', GUEST_PATH)}"
    return subprocess.run(cmd, cwd=REPO, env=env, stdin=subprocess.DEVNULL, check=False).returncode


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="action", required=True)
    fp = sub.add_parser("fetch", help="install QEMU and fetch kernel + busybox into the cache")
    fp.add_argument("--refresh", action="store_true", help="fetch the kernel and busybox again")
    rp = sub.add_parser("run", help="run CMD with a vcan0 (in QEMU unless this kernel has CAN)")
    rp.add_argument("--timeout", type=float, default=900.0, help="limit for the whole boot, s")
    rp.add_argument("--memory", type=int, default=2048, help="guest memory, MiB")
    rp.add_argument("--smp", type=int, default=1, help="guest vCPUs (each is one host thread)")
    rp.add_argument("--force-qemu", action="store_true",
                    help="use QEMU even when this kernel has CAN")
    rp.add_argument("--keep", action="store_true", help="keep the run folder (console log etc.)")
    rp.add_argument("--share", action="append", default=[], type=Path, metavar="DIR",
                    help="host folder the guest command may write, at the same path (repeatable; "
                         "the rest of the host is read-only in the guest)")
    rp.add_argument("--refresh", action="store_true", help="fetch the kernel and busybox again")
    rp.add_argument("--no-pvh", action="store_true",
                    help="boot the compressed vmlinuz instead of the uncompressed PVH vmlinux")
    rp.add_argument("cmd", nargs=argparse.REMAINDER, help="-- CMD ARGS...")
    args = ap.parse_args(argv)

    if args.action == "fetch":
        try:
            qemu, files = prepare(args.refresh)
        except PrepareError as exc:
            log(f"ERROR: {exc}")
            return EXIT_CANNOT_PREPARE
        print(f"qemu: {qemu}\nkernel: {files.kernel_package} ({files.vmlinuz})\n"
              f"modules: {' '.join(p.stem for p in files.modules)}\nbusybox: {files.busybox}")
        return 0

    # SIGTERM (CI cancelling) unwinds like Ctrl-C, so QEMU is killed and the run folder removed.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    cmd = args.cmd[1:] if args.cmd[:1] == ["--"] else args.cmd
    if not cmd:
        ap.error("run: give the command after --")
    if not args.force_qemu:
        ok, message = host_vcan_setup()
        if ok:
            return run_on_host(cmd, message)
        log(f"no SocketCAN on this host ({message}): using a QEMU guest")
    shares = tuple(p.resolve() for p in args.share)
    for p in shares:
        if not p.is_dir():
            ap.error(f"--share {p}: not a folder")
        if REPO.is_relative_to(p) or p.is_relative_to(REPO):
            ap.error(f"--share {p}: must be a folder outside the repository (which is shared already)")
    return run_in_qemu(cmd, args.timeout, args.memory, args.smp, args.keep, args.refresh, shares,
                       pvh=not args.no_pvh)


if __name__ == "__main__":
    sys.exit(main())
