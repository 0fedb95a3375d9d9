"""The folder a long run writes into, shared by `tune` and `sweep`: one run at a time owns it (a
lock), its files are written atomically, and a resume continues only the run its config started
(a digest recorded beside the results)."""
import contextlib
import hashlib
import json
import platform
from pathlib import Path

import numpy as np

from diffforce import _io
from diffforce.errors import InputError


def digest(cfg: dict) -> str:
    """A short hash of a config, recorded with a run's files so that a resume can tell its own."""
    return hashlib.sha256(json.dumps(cfg, sort_keys=True).encode()).hexdigest()[:16]


def versions() -> dict:
    """Versions of what computed a result, recorded with it."""
    import jax
    import optax
    return {"diffforce": _version(), "jax": jax.__version__, "optax": optax.__version__, "numpy": np.__version__,
            "python": platform.python_version()}


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("diffforce")
    except PackageNotFoundError:
        return "unknown"


class RunFolder:
    """The output folder of one run of `kind` ("tuning run", "sweep") for a config with `digest`.

    `owned()` holds the folder's lock while the run writes; `start(resume, found)` decides whether a
    run may begin here: a folder that holds this kind of run already needs resume (or `replace`
    first: --force), and a resume needs the digest recorded there (`found`) to be this config's.
    """

    def __init__(self, path, kind: str, digest: str):
        self.path, self.kind, self.digest = Path(path), kind, digest

    def __truediv__(self, name: str) -> Path:
        return self.path / name

    @contextlib.contextmanager
    def owned(self):
        with _io.owned(self.path):
            yield self

    def start(self, resume: bool, holds_run: bool, found_digest: str | None, record: Path) -> bool:
        """Whether the run continues the one in the folder (True) or starts afresh (False).

        holds_run: the folder has this kind of run's files; found_digest: the digest recorded in
        `record`, None where nothing was recorded that a resume could continue."""
        if not holds_run:
            return False
        if not resume:
            raise InputError(f"{self.path} holds a {self.kind} already: pass --resume to continue it, --force to replace it, "
                             "or choose another --out")
        if found_digest is None:
            return False
        if found_digest != self.digest:
            raise InputError(f"{record} was written for another config or settings (digest {found_digest!r}, this one "
                             f"{self.digest!r}): run without --resume into another --out")
        return True

    def replace(self, names) -> None:
        """Remove the run's own files and folders `names` (--force): a new run starts here."""
        import shutil
        for name in names:
            path = self / name
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path)
            elif path.exists() or path.is_symlink():
                path.unlink()

    def read_json(self, name: str, keys: tuple = (), remedy: str = "choose another --out") -> dict:
        """A JSON object recorded in the folder, holding at least `keys`; a damaged one is named
        with the remedy (an InputError), never a traceback."""
        path = self / name
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise InputError(f"{path} is damaged ({type(err).__name__}: {err}); {remedy}") from None
        missing = [k for k in keys if k not in data] if isinstance(data, dict) else list(keys)
        if not isinstance(data, dict) or missing:
            shape = f"lacks {missing[0]!r}" if isinstance(data, dict) else f"is a JSON {type(data).__name__}, not an object"
            raise InputError(f"{path} is damaged (it {shape}); {remedy}")
        return data

    def write_json(self, name: str, obj) -> None:
        _io.write_json(self / name, obj)
