"""The Minari hub side of dataset loading: where datasets live (Minari's root rule) and
:func:`download_dataset`, which checks that the server can be reached before Minari's retries and
fails in one line when it cannot. :mod:`torchrl_defog.data.minari` re-exports these names."""
from __future__ import annotations

import contextlib
import os
import shutil
import socket
import sys
from pathlib import Path

__all__ = ["DownloadError", "datasets_root", "download_dataset", "minari_root_env"]


def datasets_root(root: str | os.PathLike | None = None) -> Path:
    """``root``, else ``$MINARI_DATASETS_PATH``, else ``~/.minari/datasets`` (Minari's rule).

    Always absolute: Minari joins a relative root onto paths it already joined with it.
    """
    if root is not None:
        return Path(root).expanduser().resolve()
    env = os.environ.get("MINARI_DATASETS_PATH")
    if env:
        return Path(env).expanduser().resolve()
    return Path.home() / ".minari" / "datasets"


@contextlib.contextmanager
def minari_root_env(root: str | os.PathLike):
    """Point Minari (which reads ``$MINARI_DATASETS_PATH``) at ``root`` for a block."""
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


class DownloadError(ConnectionError):
    """The Minari server could not be reached, or a download from it failed; ``str()`` is one
    line naming the dataset, the server and the cause."""

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))

    def __str__(self) -> str:  # ConnectionError(msg) prints msg; keep it so with errno unset
        return self.args[0]


#: Seconds :func:`download_dataset` waits for a TCP connection to the server before giving up.
CONNECT_TIMEOUT = 5.0


def _remote_endpoint() -> tuple[str, int, str] | None:
    """``(host, port, what)`` that a Minari download connects to first: the Hugging Face endpoint
    (Minari's default remote ``hf://farama-minari``; ``$HF_ENDPOINT``) or Google Cloud Storage
    (``$MINARI_REMOTE=gcp://...``), or the proxy configured for it. ``None``: another remote."""
    from urllib.parse import urlsplit
    from urllib.request import getproxies, proxy_bypass

    kind = os.environ.get("MINARI_REMOTE", "hf://farama-minari").split("://", 1)[0]
    if kind == "hf":
        url = os.environ.get("HF_ENDPOINT", "https://huggingface.co")
    elif kind == "gcp":
        url = "https://storage.googleapis.com"
    else:
        return None
    u = urlsplit(url)
    what = u.hostname or url
    proxy = getproxies().get(u.scheme)
    if proxy and u.hostname and not proxy_bypass(u.hostname):
        u, what = urlsplit(proxy if "://" in proxy else f"http://{proxy}"), f"proxy for {what}"
    if not u.hostname:
        return None
    return u.hostname, u.port or (443 if u.scheme == "https" else 80), what


def _client_errors(kind: str) -> tuple[type, ...]:
    """Exception classes of the HTTP clients Minari's remotes use (huggingface_hub's ``httpx`` /
    ``httpx2``, ``requests`` and ``google.api_core`` for GCS): ``kind="connection"`` for a
    network failure, ``"any"`` for every error of theirs. Only modules already imported can have
    raised one, so none is imported here."""
    table = {
        "connection": (("httpx2", "TransportError"), ("httpx", "TransportError"),
                       ("requests", "ConnectionError"), ("requests", "Timeout"),
                       ("google.api_core.exceptions", "RetryError"), ("google.auth.exceptions", "TransportError")),
        "any": (("httpx2", "HTTPError"), ("httpx", "HTTPError"), ("requests", "RequestException"),
                ("google.api_core.exceptions", "GoogleAPIError"), ("huggingface_hub.errors", "HfHubHTTPError")),
    }
    out: list[type] = [ConnectionError, TimeoutError, socket.gaierror] if kind == "connection" else []
    for mod, name in table[kind]:
        c = getattr(sys.modules.get(mod), name, None)
        if isinstance(c, type):
            out.append(c)
    return tuple(out)


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def download_dataset(dataset_id: str, *, root: str | os.PathLike | None = None,
                     connect_timeout: float = CONNECT_TIMEOUT) -> Path:
    """Fetch ``dataset_id`` (e.g. ``"mujoco/hopper/medium-v0"``) from the Minari server into
    ``root`` with ``minari.download_dataset``; returns the dataset's directory.

    A dataset already under ``root`` is not fetched again. Before Minari is called, one TCP
    connection to the server (or its proxy) is tried for at most ``connect_timeout`` seconds:
    offline, huggingface_hub would retry for about 23 s before failing. A connection error
    during the download (``httpx``'s ``ConnectError`` and the like) is caught as well; a dataset
    directory the failed download left behind is removed.

    Raises:
        DownloadError: (a ``ConnectionError``, one line) no connection, or the download failed.
        FileNotFoundError: the server has no such dataset (Minari's ``ValueError``, one line).
    """
    import warnings

    root = datasets_root(root)
    final = root / dataset_id
    if (final / "data" / "metadata.json").is_file():
        return final
    where = (f"; download it where there is a connection (`minari download {dataset_id}`) and copy it "
             f"to {final}")
    endpoint = _remote_endpoint()
    if endpoint is not None:
        host, port, what = endpoint
        try:
            socket.create_connection((host, port), timeout=connect_timeout).close()
        except OSError as err:
            raise DownloadError(
                f"cannot download {dataset_id!r}: no connection to the Minari server "
                f"({'' if what == host else what + ', '}{host}:{port}: {_first_line(err)}){where}"
            ) from None
    existed = final.exists()
    try:
        import minari

        with minari_root_env(root), warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # Minari's "recommend a higher version"
            minari.download_dataset(dataset_id)
    except BaseException as err:
        if not existed and final.exists():
            shutil.rmtree(final, ignore_errors=True)  # a partial download is not a dataset
        if isinstance(err, ValueError):  # Minari: no such dataset / version on the server
            raise FileNotFoundError(f"no Minari dataset {dataset_id!r} on the server: {_first_line(err)}") from None
        if isinstance(err, _client_errors("connection")):
            raise DownloadError(
                f"cannot download {dataset_id!r}: the connection to the Minari server failed "
                f"({type(err).__name__}: {_first_line(err)}){where}"
            ) from None
        if isinstance(err, _client_errors("any")):
            raise DownloadError(
                f"cannot download {dataset_id!r}: the Minari server answered with an error "
                f"({type(err).__name__}: {_first_line(err)})"
            ) from None
        raise
    if not (final / "data" / "metadata.json").is_file():
        raise DownloadError(f"Minari reported {dataset_id!r} downloaded but {final / 'data' / 'metadata.json'} "
                            "is not there")
    return final
