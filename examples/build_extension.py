"""Build the installable Blender extension zip: the ``hybrid_shearwarp`` package plus its compiled renderer.

    pip install --no-build-isolation /work/main        # builds hybrid_shearwarp._core (once per change)
    python examples/build_extension.py --output-dir dist
    # -> dist/hybrid_shearwarp-<version>-linux_x64.zip; install in Blender with Edit > Preferences > Get
    #    Extensions > Install from Disk, or: blender --command extension install-file -r user_default <zip>

The package source (``addon/hybrid_shearwarp``) is staged with the ``_core`` module of the installed
``hybrid_shearwarp`` (the one ``pip install`` built for this Python) and packed by Blender's extension tool:
``blender --command extension build`` when a Blender binary is given, else the same tool's script from the
``bpy`` module (``blender_ext.py build``). The readers' libraries (pydicom, nibabel, pynrrd, OpenImageIO and
what they need beyond numpy) are downloaded from PyPI as wheels into ``--wheel-cache`` and bundled
(``--no-wheels`` leaves them out). Prints the zip's path.
"""

from __future__ import annotations

import argparse
import importlib.util
import shutil
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

PACKAGE_SOURCE = Path(__file__).resolve().parent.parent / "addon" / "hybrid_shearwarp"
# The readers' libraries (and what they need beyond numpy, which Blender has), bundled as wheels.
READER_WHEELS = ["pydicom>=3.0,<4", "nibabel==5.4.2", "pynrrd>=1.1,<2", "packaging", "typing_extensions",
                 "importlib-resources", "OpenImageIO>=3.0,<3.1"]


def download_wheels(destination: Path) -> list[Path]:
    """Wheels of READER_WHEELS for Blender's Python 3.11 on linux-x64, from PyPI (pip reuses what is there)."""
    destination.mkdir(parents=True, exist_ok=True)
    subprocess.run([sys.executable, "-m", "pip", "download", "--quiet", "--no-deps", "--only-binary=:all:",
                    "--python-version", "3.11", "--platform", "manylinux2014_x86_64", "--platform", "any",
                    "--dest", str(destination), *READER_WHEELS], check=True)
    return sorted(destination.glob("*.whl"))


def compiled_module() -> Path:
    spec = importlib.util.find_spec("hybrid_shearwarp._core")
    if spec is None or spec.origin is None:
        raise SystemExit("hybrid_shearwarp._core is not built: run `pip install --no-build-isolation .`")
    return Path(spec.origin)


def extension_tool(blender: str | None) -> list[str]:
    """The command that runs Blender's extension builder."""
    if blender:
        return [blender, "--background", "--factory-startup", "--command", "extension"]
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise SystemExit("neither --blender nor the bpy module is available to build the extension")
    bpy_root = Path(next(iter(spec.submodule_search_locations)))
    scripts = sorted(bpy_root.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not scripts:
        raise SystemExit(f"Blender's extension tool (blender_ext.py) was not found under {bpy_root}")
    return [sys.executable, str(scripts[-1])]


def build_extension(output_dir: Path, blender: str | None = None, wheels: list[Path] | None = None) -> Path:
    """Stage the package with its compiled module (and ``wheels``, listed in the manifest) and build the zip
    into ``output_dir``; returns its path."""
    output_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="hybrid_shearwarp_extension_") as staging:
        source = Path(staging) / "hybrid_shearwarp"
        shutil.copytree(PACKAGE_SOURCE, source, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.so"))
        module = compiled_module()
        shutil.copy2(module, source / module.name)
        if wheels:
            (source / "wheels").mkdir()
            for wheel in wheels:
                shutil.copy2(wheel, source / "wheels" / wheel.name)
            listed = ", ".join(f'"./wheels/{wheel.name}"' for wheel in wheels)
            manifest_path = source / "blender_manifest.toml"
            text = manifest_path.read_text()
            first_table = text.index("\n[")  # a top-level key must come before the first [table]
            manifest_path.write_text(f"{text[:first_table]}\nwheels = [{listed}]\n{text[first_table:]}")
        subprocess.run([*extension_tool(blender), "build", "--source-dir", str(source),
                        "--output-dir", str(output_dir), "--split-platforms"], check=True)
    manifest = tomllib.loads((PACKAGE_SOURCE / "blender_manifest.toml").read_text())
    (platform,) = manifest["platforms"]  # one zip per platform; the compiled module fits exactly one
    built = output_dir / f"{manifest['id']}-{manifest['version']}-{platform.replace('-', '_')}.zip"
    if not built.is_file():
        raise SystemExit(f"the extension tool did not write {built}")
    return built


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--output-dir", type=Path, default=Path("dist"), help="where the zip goes (dist/)")
    parser.add_argument("--blender", help="a Blender binary to build with (default: the bpy module's tool)")
    parser.add_argument("--wheel-cache", type=Path, default=Path("dist") / "wheels",
                        help="where the readers' wheels are downloaded to and reused from (dist/wheels)")
    parser.add_argument("--no-wheels", action="store_true",
                        help="leave out the readers' libraries (DICOM, NIfTI, NRRD, image stacks)")
    args = parser.parse_args()
    wheels = None if args.no_wheels else download_wheels(args.wheel_cache)
    print(build_extension(args.output_dir, args.blender, wheels))


if __name__ == "__main__":
    main()
