"""Build the ROS 2 interface packages the wheels lack into the virtual environment, the way
colcon + rosidl_generate_interfaces would: the project's own `cmaml_ros_interfaces` (the
Finetune action) and `tf2_msgs` (TFMessage only, for /tf and /tf_static; its definition is
upstream's, so the type and its hash are the ones every ROS tf listener uses).

Why by hand: the PyPI ROS wheels carry the rosidl generators and the runtime libraries but
no ament_cmake, no tf2_msgs, no action type that fits fine-tuning, and no `colcon`; so this runs the
rosidl generators through their Python API (rosidl_cli's extensions; the CLI itself refuses
the wheels' duplicated entry points) and compiles what they write with the system compiler.
Layout as a ROS install: libraries in <venv>/lib (on the wheels' LD_LIBRARY_PATH), headers
in <venv>/include/<pkg>, the Python package in site-packages, the ament index marker in
<venv>/share. The interfaces are .idl files (rosidl's own format, under interfaces/<pkg>/), so
no catkin_pkg is needed to translate .msg / .action files.

Usage: python scripts/build_interfaces.py [--check]   (--check: only say if it is built)
"""

from __future__ import annotations

import argparse
import hashlib
import os
import pathlib
import shutil
import subprocess
import sys
import sysconfig
import tempfile

ROOT = pathlib.Path(__file__).resolve().parent.parent
# package -> the packages its interfaces use (their libraries are linked, their .idl included)
PACKAGES = {
    "cmaml_ros_interfaces": (
        "action_msgs",
        "builtin_interfaces",
        "unique_identifier_msgs",
        "service_msgs",
    ),
    "tf2_msgs": ("builtin_interfaces", "std_msgs", "geometry_msgs"),
}
PREFIX = pathlib.Path(sys.prefix)
SITE = pathlib.Path(sysconfig.get_paths()["purelib"])
LIB_DIRS: list[pathlib.Path] = []  # where the package's own libraries are while it builds
# The package being built (set by `build`; the steps below read them).
PKG = ""
DEPS: tuple[str, ...] = ()
IDL: list[pathlib.Path] = []


def _select(pkg: str) -> None:
    global PKG, DEPS, IDL
    PKG, DEPS = pkg, PACKAGES[pkg]
    IDL = sorted((ROOT / "interfaces" / pkg).glob("*/*.idl"))
    LIB_DIRS.clear()


def _stamp(pkg: str) -> pathlib.Path:
    return SITE / pkg / ".built-from"


def _digest(pkg: str) -> str:
    h = hashlib.sha256()
    for p in [*sorted((ROOT / "interfaces" / pkg).glob("*/*.idl")), pathlib.Path(__file__)]:
        h.update(p.read_bytes())
    return h.hexdigest()


def _generate(out: pathlib.Path) -> None:
    os.environ.setdefault("AMENT_PREFIX_PATH", str(PREFIX))
    from rosidl_generator_c.cli import GenerateC
    from rosidl_generator_py.cli import GeneratePython
    from rosidl_typesupport_c.cli import GenerateCTypesupport
    from rosidl_typesupport_fastrtps_c.cli import GenerateFastRTPSCTypesupport
    from rosidl_typesupport_introspection_c.cli import GenerateIntrospectionCTypesupport

    files = [f"{ROOT / 'interfaces' / PKG}:{p.relative_to(ROOT / 'interfaces' / PKG)}" for p in IDL]
    inc = [str(PREFIX / "share" / d) for d in DEPS]
    # rmw_fastrtps_cpp serialises with the fastrtps typesupport and registers the type's
    # description with the introspection one: rosidl_typesupport_c dispatches to both.
    impls = ["rosidl_typesupport_fastrtps_c", "rosidl_typesupport_introspection_c"]
    for name, ext in (
        ("c", GenerateC("c")),
        ("fastrtps_c", GenerateFastRTPSCTypesupport("fastrtps_c")),
        ("introspection_c", GenerateIntrospectionCTypesupport("introspection_c")),
        ("typesupport_c", GenerateCTypesupport("c", typesupport_implementations=impls)),
        ("py", GeneratePython("py", typesupport_implementations=["rosidl_typesupport_c"])),
    ):
        ext.generate(PKG, files, inc, output_path=out / name)


def _cc(sources, target: pathlib.Path, includes, libs, cxx=False) -> None:
    """Compile and link one shared object (this package's own libraries are next to it)."""
    cmd = [
        "g++" if cxx else "gcc",
        *(f"-L{d}" for d in LIB_DIRS),
        "-shared",
        "-fPIC",
        "-O2",
        *(["-std=c++17"] if cxx else []),
        *(f"-I{i}" for i in includes),
        *map(str, sources),
        "-o",
        str(target),
        f"-L{target.parent}",
        f"-L{PREFIX / 'lib'}",
        *(f"-l{lib}" for lib in libs),
        "-Wl,-rpath,$ORIGIN",
    ]
    subprocess.run(cmd, check=True)


def build(pkg: str) -> None:
    _select(pkg)
    lib, include = PREFIX / "lib", PREFIX / "include" / PKG
    with tempfile.TemporaryDirectory() as tmp:
        gen = pathlib.Path(tmp) / "gen"
        _generate(gen)
        # headers as an install has them: include/<pkg>/<pkg>/action/...
        hdr = pathlib.Path(tmp) / "include" / PKG
        for part in ("c", "fastrtps_c", "introspection_c"):
            shutil.copytree(gen / part, hdr, dirs_exist_ok=True)
        # every installed package's headers (an install has include/<pkg>/<pkg>/...)
        includes = [
            pathlib.Path(tmp) / "include",
            *sorted((PREFIX / "include").iterdir()),
            PREFIX / "include",  # (fastcdr's headers are include/fastcdr/)
        ]
        out = pathlib.Path(tmp) / "lib"
        out.mkdir()
        LIB_DIRS.append(out)
        py_inc = [sysconfig.get_paths()["include"], *_numpy_include()]
        lib_of = lambda kind: f"{PKG}__{kind}"  # noqa: E731
        # (library, its sources, what it links: this package's libraries, each dependency's
        # library of the kinds named, the runtime's libraries; C++ or C), in build order
        steps = [
            ("rosidl_generator_c", "c/*/detail/*.c", [], ["rosidl_generator_c"], [], False),
            (
                "rosidl_typesupport_fastrtps_c",
                "fastrtps_c/*/detail/*.cpp",
                ["rosidl_generator_c"],
                ["rosidl_typesupport_fastrtps_c", "rosidl_generator_c"],
                [
                    "rosidl_typesupport_fastrtps_c",
                    "rosidl_typesupport_fastrtps_cpp",
                    "fastcdr",
                    "rmw",
                ],
                True,
            ),
            (
                "rosidl_typesupport_introspection_c",
                "introspection_c/*/detail/*.c",
                ["rosidl_generator_c"],
                ["rosidl_typesupport_introspection_c", "rosidl_generator_c"],
                ["rosidl_typesupport_introspection_c"],
                False,
            ),
            (  # dispatches to the two above, loaded by name at run time
                "rosidl_typesupport_c",
                "typesupport_c/*/*.cpp",
                ["rosidl_generator_c"],
                ["rosidl_typesupport_c"],
                ["rosidl_typesupport_c", "rcpputils"],
                True,
            ),
            (
                "rosidl_generator_py",
                "py/*/_*_s.c",
                ["rosidl_generator_c", "rosidl_typesupport_c"],
                ["rosidl_generator_py", "rosidl_generator_c", "rosidl_typesupport_c"],
                [],
                False,
            ),
        ]
        for kind, sources, own, deps, runtime, cxx in steps:
            _cc(
                sorted(gen.glob(sources)),
                out / f"lib{lib_of(kind)}.so",
                [*includes, *py_inc] if kind == "rosidl_generator_py" else includes,
                [
                    *map(lib_of, own),
                    *(f"{d}__{k}" for k in deps for d in DEPS),
                    *runtime,
                    "rosidl_runtime_c",
                    "rcutils",
                ],
                cxx=cxx,
            )
        ext = sysconfig.get_config_var("EXT_SUFFIX")
        pkg_dir = pathlib.Path(tmp) / "py" / PKG
        shutil.copytree(gen / "py", pkg_dir, ignore=shutil.ignore_patterns("*.c"))
        (pkg_dir / "__init__.py").touch()
        _cc(
            [gen / "py" / f"_{PKG}_s.ep.rosidl_typesupport_c.c"],
            pkg_dir / f"{PKG}_s__rosidl_typesupport_c{ext}",
            [*includes, *py_inc],
            [
                *map(lib_of, ("rosidl_generator_py", "rosidl_typesupport_c", "rosidl_generator_c")),
                "rosidl_runtime_c",
                "rcutils",
                "rmw",
            ],
        )
        # install
        for so in out.iterdir():
            shutil.copy2(so, lib / so.name)
        shutil.rmtree(include, ignore_errors=True)
        shutil.copytree(pathlib.Path(tmp) / "include", include)
        shutil.rmtree(SITE / PKG, ignore_errors=True)
        shutil.copytree(pkg_dir, SITE / PKG)
        index = PREFIX / "share" / "ament_index" / "resource_index" / "packages"
        index.mkdir(parents=True, exist_ok=True)
        (index / PKG).touch()
        _stamp(PKG).write_text(_digest(PKG) + "\n")


def _numpy_include() -> list[str]:
    import numpy

    return [numpy.get_include()]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="exit 1 unless built from these files")
    args = ap.parse_args()
    stale = [
        pkg
        for pkg in PACKAGES
        if not (_stamp(pkg).exists() and _stamp(pkg).read_text().strip() == _digest(pkg))
    ]
    if args.check:
        return 1 if stale else 0
    for pkg in PACKAGES:
        if pkg in stale:
            build(pkg)
            print(f"{pkg}: built into {PREFIX}")
        else:
            print(f"{pkg}: up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
