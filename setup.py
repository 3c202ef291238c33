"""The build's two checks and its one compiled module (the rest of the build is pyproject.toml).

- twin/arm/_scalar.c, the arm's single-configuration kinematics (the closed form, the numeric
  IK's search, the Jacobian), built by the install with the machine's C compiler. No fused
  multiply-add, so its results are those of the same maths in Python, bit for bit.
- The dashboard's browser libraries (uPlot, swagger-ui) and the OPC UA nodesets come from
  npm (`npm ci --prefix web`, pinned by web/package-lock.json) and travel in the wheel and
  the sdist as package data. A wheel or an sdist built without them would install in
  silence and serve a dashboard with no charts, no /docs and no OPC UA: the build stops
  instead and says what to run. (An editable install, `make`'s, serves them from
  web/node_modules, which `make run` fills.)
"""

from pathlib import Path

import numpy
from setuptools import Extension, setup
from setuptools.command.build_py import build_py
from setuptools.command.sdist import sdist

HERE = Path(__file__).resolve().parent
#: what the server takes from web/node_modules (pyproject.toml's package data): the browser
#: files it serves, and the OPC UA nodesets its gateway imports (server/opcua/space.py)
NPM_FILES = ("uplot/dist/uPlot.iife.min.js", "uplot/dist/uPlot.min.css",
             "swagger-ui-dist/swagger-ui-bundle.js", "swagger-ui-dist/swagger-ui.css",
             "swagger-ui-dist/favicon-32x32.png",
             *(f"node-opcua-nodesets/nodesets/Opc.Ua.{name}.NodeSet2.xml"
               for name in ("Di", "IA", "Robotics")))


def require_browser_files() -> None:
    """Stop the build when the dashboard's browser libraries are missing."""
    modules = HERE / "web" / "node_modules"
    missing = [name for name in NPM_FILES if not (modules / name).is_file()]
    if missing:
        raise SystemExit(
            f"armtwin: the files from npm (the dashboard's libraries, the OPC UA nodesets) are "
            f"missing from web/node_modules "
            f"({', '.join(missing)}): run `npm ci --prefix web` (Node.js and npm; `make run` "
            f"does it) before building a wheel or an sdist, or install from a wheel or an "
            f"sdist that carries them")


class BuildPy(build_py):
    def run(self) -> None:
        if not self.editable_mode:
            require_browser_files()
        super().run()


class Sdist(sdist):
    def run(self) -> None:
        require_browser_files()
        super().run()


setup(ext_modules=[Extension("twin.arm._scalar", ["twin/arm/_scalar.c"],
                             include_dirs=[numpy.get_include()],  # it returns numpy arrays
                             extra_compile_args=["-O2", "-ffp-contract=off"])],
      cmdclass={"build_py": BuildPy, "sdist": Sdist})
