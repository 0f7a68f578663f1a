"""Where the project's model files live, and the package map that finds them.

The models are the project's own (authored from the parameter table in
`models/iiwa14_parameters.json`); nothing here refers to `drake_models`,
which Drake downloads at run time.
"""

from pathlib import Path

PACKAGE_NAME = "dualarm_drake"


def models_dir() -> Path:
    """The `models/` directory: inside the installed package (wheel) or at the
    top of the source tree (editable install)."""
    here = Path(__file__).resolve().parents[1]  # the package directory
    for candidate in (here / "models", here.parent / "models"):
        if (candidate / "package.xml").is_file():
            return candidate
    raise FileNotFoundError(
        f"cannot find the dualarm_drake models directory (looked for package.xml in "
        f"{here / 'models'} and {here.parent / 'models'}); reinstall the package"
    )


def model_path(name: str) -> Path:
    path = models_dir() / name
    if not path.is_file():
        raise FileNotFoundError(f"model file '{name}' is missing from {models_dir()}")
    return path


def register_package(parser) -> None:
    """Makes `package://dualarm_drake/...` resolve to `models/` for a Parser."""
    package_map = parser.package_map()
    if not package_map.Contains(PACKAGE_NAME):
        package_map.Add(PACKAGE_NAME, str(models_dir()))
