"""``load(spec)``: a model from the strings that the command line and study files give."""

from __future__ import annotations

import importlib
import importlib.util
import sys
from pathlib import Path

from robotmpc.errors import ConfigError
from robotmpc.models.arms.loading import is_arm_spec, is_arm_toml, load_arm
from robotmpc.models.base import Model
from robotmpc.models.two_link import ArmParameters, arm_model, as_model

__all__ = ["MODEL_SPEC_HELP", "load"]

MODEL_SPEC_HELP = (
    "benchmark, mismatched, FILE.toml (two-link parameters or an [arm] table), an arm name "
    "(robotmpc robots), FILE.urdf, FILE.xml (MJCF) or module:callable"
)


def load(spec: str) -> Model:
    """The model that ``spec`` names.

    - ``benchmark``, ``mismatched``: the report's two-link arms;
    - ``FILE.toml``: a two-link parameter file (eight parameters or a ``[physical]`` table),
      or an arm file (an ``[arm]`` table, see ``robotmpc.models.arms.loading``);
    - an arm name (``robotmpc robots``), ``FILE.urdf`` or ``FILE.xml`` (MJCF): a real arm;
    - ``module:callable`` or ``path/to/file.py:callable``: a Python callable that takes no
      argument and returns a model (an ``OdeModel``, a ``TwoLinkArm`` or ``ArmParameters``).
    """
    if not isinstance(spec, str) or not spec:
        raise ConfigError(f"model must be {MODEL_SPEC_HELP}, got {spec!r}")
    if is_arm_spec(spec) or (spec.endswith(".toml") and is_arm_toml(Path(spec))):
        return load_arm(spec)
    if spec in ("benchmark", "mismatched") or spec.endswith(".toml"):
        return arm_model(ArmParameters.named(spec))
    if ":" in spec:
        return _from_callable(spec)
    raise ConfigError(f"model must be {MODEL_SPEC_HELP}, got `{spec}`")


def _from_callable(spec: str) -> Model:
    where, _, attribute = spec.rpartition(":")
    if not where or not attribute.isidentifier():
        raise ConfigError(f"model `{spec}` must have the form module:callable")
    try:
        module = _module_from_file(Path(where)) if where.endswith(".py") else importlib.import_module(where)
    except ConfigError:
        raise
    except Exception as exc:  # an import error of the user's module, whatever it is
        raise ConfigError(f"model `{spec}`: cannot import `{where}`: {exc}") from None
    factory = getattr(module, attribute, None)
    if not callable(factory):
        raise ConfigError(f"model `{spec}`: `{where}` has no callable `{attribute}`")
    try:
        model = factory()
    except ConfigError:
        raise
    except Exception as exc:
        raise ConfigError(f"model `{spec}`: `{attribute}()` failed: {type(exc).__name__}: {exc}") from None
    return as_model(model, f"the result of {spec}")


def _module_from_file(path: Path) -> object:
    if not path.is_file():
        raise ConfigError(f"model file `{path}` does not exist")
    name = f"robotmpc_user_model_{abs(hash(path.resolve()))}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ConfigError(f"model file `{path}` cannot be imported")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]  # the next load must see the user's error again, not half a module
        raise
    return module
