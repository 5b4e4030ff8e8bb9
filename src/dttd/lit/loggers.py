"""The run's loggers: built from ``cfg.logger``; W&B never blocks a run.

An online W&B run without an API key or a reachable server falls back to offline logging (with
a warning), so the run goes on and writes its local outputs; ``wandb sync`` uploads it later.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

from hydra.utils import instantiate
from lightning.pytorch.loggers import Logger, WandbLogger
from lightning.pytorch.utilities import rank_zero_only, rank_zero_warn
from omegaconf import DictConfig, open_dict

from dttd.lit.config import resolved_container

__all__ = ["WANDB_CONNECT_TIMEOUT", "WANDB_INIT_TIMEOUT", "build_loggers", "finish_loggers"]


def build_loggers(
    cfg: DictConfig, resume_run_id: str | None, hparams: dict[str, Any] | None = None
) -> list[Logger]:
    """The configured loggers, started, with ``hparams`` (default: the resolved ``cfg``)
    logged. W&B never blocks the run: an online W&B run without an API key or without a
    reachable server falls back to offline logging (with a warning), so the run goes on and its
    local outputs are written; ``wandb sync`` uploads it later."""
    if not cfg.get("logger"):
        return []
    logger_cfg = cfg.logger.copy()
    if resume_run_id and "wandb" in logger_cfg:
        with open_dict(logger_cfg):
            logger_cfg.wandb.id = resume_run_id
            logger_cfg.wandb.resume = "allow"
    if hparams is None:
        hparams = resolved_container(cfg)
    loggers = []
    for node in logger_cfg.values():
        if not (isinstance(node, DictConfig) and "_target_" in node):
            continue
        if _is_wandb(node):
            loggers.append(_start_wandb(node, hparams))
            continue
        logger = instantiate(node)
        logger.log_hyperparams(hparams)
        loggers.append(logger)
    return loggers


#: Seconds to wait for the W&B server (connection probe, then ``wandb.init``) before going offline.
WANDB_CONNECT_TIMEOUT = 5.0
WANDB_INIT_TIMEOUT = 30  # WANDB_INIT_TIMEOUT in the environment wins


def _is_wandb(node: DictConfig) -> bool:
    return str(node.get("_target_", "")).rsplit(".", 1)[-1] == "WandbLogger"


def _wandb_offline(node: DictConfig) -> bool:
    mode = os.environ.get("WANDB_MODE", "").lower()
    return bool(node.get("offline")) or mode in ("offline", "dryrun", "disabled")


def _wandb_online_problem() -> str | None:
    """Why an online W&B run cannot start here (no API key, server unreachable), or None."""
    import netrc
    import socket
    from urllib.parse import urlsplit

    url = os.environ.get("WANDB_BASE_URL", "https://api.wandb.ai").rstrip("/")
    parts = urlsplit(url if "://" in url else f"https://{url}")
    host = parts.hostname or "api.wandb.ai"
    if not (os.environ.get("WANDB_API_KEY") or os.environ.get("WANDB_IDENTITY_TOKEN_FILE")):
        try:
            path = os.environ.get("NETRC") or os.path.join(os.path.expanduser("~"), ".netrc")
            found = netrc.netrc(path).authenticators(host) if os.path.isfile(path) else None
        except (OSError, netrc.NetrcParseError):
            found = None
        if not found:
            return f"no W&B API key for {host} (set WANDB_API_KEY or run `wandb login`)"
    if any(os.environ.get(v) for v in ("HTTPS_PROXY", "https_proxy", "HTTP_PROXY", "http_proxy",
                                       "ALL_PROXY", "all_proxy")):  # fmt: skip
        return None  # the connection goes through a proxy: let wandb.init (bounded) find out
    port = parts.port or (80 if parts.scheme == "http" else 443)
    try:
        with socket.create_connection((host, port), timeout=WANDB_CONNECT_TIMEOUT):
            return None
    except OSError as err:
        return f"the W&B server {url} is unreachable ({err})"


def _offline_wandb_node(node: DictConfig) -> DictConfig:
    offline = node.copy()
    with open_dict(offline):
        offline.offline = True
        offline.mode = "offline"  # explicit: wandb keeps the settings of a failed online start
        if "log_model" in offline:
            offline.log_model = False  # nothing can be uploaded offline
    return offline


def _start_wandb(node: DictConfig, hparams: dict) -> Logger:
    """A started W&B logger: online if asked and possible, else offline (with a warning)."""
    online = not _wandb_offline(node)
    problem = _wandb_online_problem() if online else None
    if problem:
        rank_zero_warn(f"W&B: {problem}; logging OFFLINE instead (upload later: wandb sync).")
        node, online = _offline_wandb_node(node), False
    if online:
        os.environ.setdefault("WANDB_INIT_TIMEOUT", str(WANDB_INIT_TIMEOUT))
    logger = instantiate(node)
    try:
        logger.log_hyperparams(hparams)  # starts the W&B run (wandb.init)
    except Exception as err:  # wandb raises UsageError, CommError, AuthenticationError, ...
        if not online:
            raise
        first = (str(err).strip().splitlines() or [""])[0]
        rank_zero_warn(
            f"W&B: the online run could not start ({type(err).__name__}: {first}); "
            "logging OFFLINE instead (upload later: wandb sync)."
        )
        _finish_wandb_quietly()
        logger = instantiate(_offline_wandb_node(node))
        logger.log_hyperparams(hparams)
    return logger


def _finish_wandb_quietly() -> None:
    try:
        import wandb

        if wandb.run is not None:
            wandb.finish(exit_code=1)
    except Exception:  # a failed online start may leave nothing to finish
        pass


def finish_loggers(loggers: Sequence[Logger]) -> None:
    """Flush and close the loggers (a W&B run is finished so its files are complete)."""
    for logger in loggers:
        logger.finalize("success")
        # `rank` is set on the function at import by lightning; its overloaded stub lacks it
        if isinstance(logger, WandbLogger) and rank_zero_only.rank == 0:  # type: ignore[attr-defined]
            logger.experiment.finish()
