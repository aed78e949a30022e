"""Priors by name: the built-in ones and those of the ``groomfit.priors`` entry point.

    from prior.registry import load_prior, prior_names
    prior = load_prior("freq-pca")          # a prior.protocol.Prior
    prior_names()                          # ['groomgen', 'spatial-vae', 'freq-pca', 'none', ...]

A third-party package registers a prior without editing groomfit, in its
``pyproject.toml``::

    [project.entry-points."groomfit.priors"]
    bezier = "bezier_prior:load"

where ``load(**options)`` returns an object with every member of
:class:`prior.protocol.Prior` (``examples/bezier_prior`` is a complete one).
Built-in names win over entry points of the same name.
"""

from __future__ import annotations

from collections.abc import Callable
from importlib.metadata import entry_points

from prior import GroomfitError
from prior.protocol import Prior, check_prior

__all__ = ["BUILTIN", "ENTRY_POINT_GROUP", "load_prior", "prior_names", "describe_priors"]

ENTRY_POINT_GROUP = "groomfit.priors"


def _groomgen(**options):
    from prior.model import GroomPrior

    return GroomPrior.load(**options)


def _spatial(**options):
    from prior.model import GroomPrior
    from prior.weights import WEIGHTS_DIR

    return GroomPrior.load(WEIGHTS_DIR / "spatial", name="spatial-vae", **options)


def _freq_pca(**options):
    from prior.freq_pca import load_freq_pca

    return load_freq_pca(**options)


def _none(**options):
    from prior.points_prior import PointsPrior

    return PointsPrior(**options)


BUILTIN: dict[str, tuple[Callable[..., Prior], str]] = {
    "groomgen": (_groomgen, "strand-VAE + hairstyle-VAE on the frequency code (the shipped prior)"),
    "spatial-vae": (_spatial, "the same VAEs on root-relative points (paper Sec. 4.3 ablation)"),
    "freq-pca": (_freq_pca, "PCA of the frequency code + a Gaussian over guide maps (linear)"),
    "none": (_none, "raw guide points with smoothness only (prior-free)"),
}


def _entry_points() -> dict:
    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP) if ep.name not in BUILTIN}


def prior_names() -> list[str]:
    """Built-in names first, then the entry points' in name order."""
    return list(BUILTIN) + sorted(_entry_points())


def describe_priors() -> list[tuple[str, str]]:
    """``(name, one line)`` of every known prior."""
    rows = [(n, d) for n, (_, d) in BUILTIN.items()]
    return rows + [(n, f"entry point {ep.value}") for n, ep in sorted(_entry_points().items())]


def load_prior(name: str, device: str = "cpu", **options) -> Prior:
    """The prior ``name`` on ``device``, checked against :class:`prior.protocol.Prior`.

    Raises:
        GroomfitError: an unknown name, a prior whose weights are missing, or an
        entry point that fails to load or returns something that is not a Prior.
    """
    if name in BUILTIN:
        prior = BUILTIN[name][0](**options)
    else:
        eps = _entry_points()
        if name not in eps:
            raise GroomfitError(f"unknown prior {name!r}; known: {', '.join(prior_names())}")
        try:
            factory = eps[name].load()
            prior = factory(**options)
        except GroomfitError:
            raise
        except Exception as e:  # a third party's bug: say whose
            raise GroomfitError(
                f"prior {name!r} (entry point {eps[name].value}) failed to load: {e}"
            ) from e
    prior = check_prior(prior, f"prior {name!r}")
    try:
        moved = prior.to(device)
    except GroomfitError:
        raise
    except Exception as e:
        raise GroomfitError(f"prior {name!r}: cannot move it to {device} ({e})") from e
    return check_prior(moved, f"prior {name!r}.to({device!r})")
