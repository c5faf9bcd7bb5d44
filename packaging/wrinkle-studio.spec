# PyInstaller spec for Wrinkle Studio: one folder `dist/wrinkle-studio/` with the executable
# `wrinkle-studio` (the `wrinkles` command: no arguments opens the application).
#
# Build with `bash packaging/build.sh` (or `pyinstaller packaging/wrinkle-studio.spec` from the
# repository root). What it bundles and why:
# - the app and the statistics library, every submodule (Qt windows and store plugins are
#   imported lazily, so the import scan alone would miss some), and imagecodecs' PNG codec
#   (libpng; imagecodecs imports its codecs lazily, so the scan would miss it);
# - PySide6's Qt plugins through PyInstaller's own PySide6 hooks: on Linux `platforms/`
#   (xcb, offscreen, wayland), `xcbglintegrations/`, `imageformats/`, `platformthemes/`,
#   `iconengines/`; this spec fails the build when xcb or the image formats are missing;
# - the GLSL shaders (`app/ui/shaders/`) and the face templates (`app/engine/templates/`),
#   at the paths the code reads them from beside its modules;
# - the engine's Python sources, as data, and the runtime hook `rthooks/numba_cache.py`:
#   Numba's on-disk cache (`cache=True`) uses NUMBA_CACHE_DIR only for kernels whose source
#   file it finds. The cache itself is not bundled (the bundle is read-only and compiled
#   kernels are per CPU): `app.engine` sets NUMBA_CACHE_DIR to ~/.cache/wrinkle-studio/numba
#   (or $XDG_CACHE_HOME/...) when unset, so the first start compiles and later starts load
#   the kernels from there.
# Dask (the `batch` extra) is left out: `wrinkle-studio batch ...` says how to get it.
import sys
from pathlib import Path

from PyInstaller.utils.hooks import collect_submodules

REPO = Path(SPECPATH).resolve().parent
NAME = "wrinkle-studio"
STRIP = False  # stripping breaks the wheels' auditwheel-patched libraries (NumPy's OpenBLAS will not load)
ICONS = {"win32": REPO / "packaging" / "windows" / "wrinkle-studio.ico",  # made from the SVG, see README
         "darwin": REPO / "packaging" / "macos" / "wrinkle-studio.icns"}

datas = [
    (str(REPO / "app" / "ui" / "shaders"), "app/ui/shaders"),
    (str(REPO / "app" / "engine" / "templates"), "app/engine/templates"),
    (str(REPO / "packaging" / "linux" / "studio.wrinkle.WrinkleStudio.svg"), "share/icons"),
]
datas += [(str(p), "app/engine") for p in sorted((REPO / "app" / "engine").glob("*.py"))]

# imagecodecs loads each codec lazily: only libpng's (`_png`, with the helpers it imports) is used.
hiddenimports = (collect_submodules("app") + collect_submodules("stats_library")
                 + ["imagecodecs._png", "imagecodecs._shared", "imagecodecs._shared_cython"])
excludes = ["dask", "distributed", "tkinter", "pytest", "pytestqt", "IPython", "matplotlib", "pandas",
            "PySide6.QtWebEngineCore", "PySide6.QtQuick", "PySide6.QtQml", "PySide6.Qt3DCore", "PyQt5", "PyQt6"]

a = Analysis(
    [str(REPO / "app" / "__main__.py")],
    pathex=[str(REPO)],
    datas=datas,
    hiddenimports=hiddenimports,
    excludes=excludes,
    runtime_hooks=[str(REPO / "packaging" / "rthooks" / "numba_cache.py")],
    noarchive=False,
)

plugins = {"/".join(parts[parts.index("plugins") + 1:]) for parts in (Path(entry[0]).parts for entry in a.binaries)
           if "plugins" in parts}
if sys.platform.startswith("linux"):
    wanted = ("platforms/libqxcb.so", "imageformats/")
    missing = [w for w in wanted if not any(p.startswith(w) for p in plugins)]
    if missing:
        raise SystemExit(f"{NAME}.spec: Qt plugins missing from the bundle: {missing}; found {sorted(plugins)}")

pyz = PYZ(a.pure)
exe = EXE(
    pyz,
    a.scripts,
    [],
    exclude_binaries=True,
    name=NAME,
    console=True,
    strip=STRIP,
    upx=False,
    icon=str(ICONS["win32"]) if sys.platform == "win32" and ICONS["win32"].is_file() else None,
)
coll = COLLECT(exe, a.binaries, a.datas, strip=STRIP, upx=False, name=NAME)

if sys.platform == "darwin":
    app = BUNDLE(coll, name="Wrinkle Studio.app", icon=str(ICONS["darwin"]) if ICONS["darwin"].is_file() else None,
                 bundle_identifier="studio.wrinkle.WrinkleStudio",
                 info_plist={"NSHighResolutionCapable": True, "LSMinimumSystemVersion": "11.0"})
