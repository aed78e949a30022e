"""prior.protocol: the member list matches the Prior protocol, and check_prior
names what a prior lacks or gets wrong."""

import typing

import pytest

from prior import GroomfitError
from prior.protocol import MEMBERS, Prior, check_prior
from prior.registry import load_prior


def test_members_list_matches_the_protocol():
    hints = set(typing.get_type_hints(Prior)) | {
        n for n, v in vars(Prior).items() if callable(v) and not n.startswith("_")
    }
    assert set(MEMBERS) == hints


def test_check_prior_names_missing_members():
    class Half:
        name = "half"
        hairstyle_size = 0

    with pytest.raises(GroomfitError, match="lacks head, roots"):
        check_prior(Half(), "prior 'half'")
    bad = load_prior("none")
    bad.strand_lr = "fast"
    with pytest.raises(GroomfitError, match="strand_lr must be a number > 0"):
        check_prior(bad)
