"""Optional dependencies of training: a clear message when the ``train`` extra is missing."""

from __future__ import annotations

__all__ = ["MissingExtraError", "require_sb3", "require_optuna", "INSTALL_HINT"]

INSTALL_HINT = 'pip install "asym-biped[train]"'


class MissingExtraError(ImportError):
    """The ``train`` extra (stable-baselines3, pyyaml, ...) is not installed."""


def require_sb3(what: str = "asym-biped train") -> None:
    """Import stable-baselines3 and pyyaml, or raise MissingExtraError with the install command."""
    missing = []
    for module, dist in (("stable_baselines3", "stable-baselines3"), ("yaml", "pyyaml")):
        try:
            __import__(module)
        except ImportError:
            missing.append(dist)
    if missing:
        raise MissingExtraError(f"{what} needs the 'train' extra ({', '.join(missing)} missing): "
                                f"install it with `{INSTALL_HINT}`")


def require_optuna() -> None:
    """``asym-biped search`` needs optuna too (part of the ``train`` extra)."""
    require_sb3("asym-biped search")
    try:
        __import__("optuna")
    except ImportError:
        raise MissingExtraError(f"asym-biped search needs optuna (part of the 'train' extra): install it with "
                                f"`{INSTALL_HINT}`") from None
