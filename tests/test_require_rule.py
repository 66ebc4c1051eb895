"""The optional-part rule itself: skip with a reason, or fail under LEGCAP_REQUIRE_ALL=1."""

import pytest

import conftest


def test_a_missing_part_skips_with_its_reason(monkeypatch):
    monkeypatch.setattr(conftest, "REQUIRE_ALL", False)
    with pytest.raises(pytest.skip.Exception, match="frobnicator not installed"):
        conftest.require(False, "frobnicator not installed")


def test_a_missing_part_fails_when_everything_is_required(monkeypatch):
    monkeypatch.setattr(conftest, "REQUIRE_ALL", True)
    with pytest.raises(pytest.fail.Exception, match=r"LEGCAP_REQUIRE_ALL=1\): frobnicator"):
        conftest.require(False, "frobnicator not installed")


def test_a_present_part_neither_skips_nor_fails(monkeypatch):
    monkeypatch.setattr(conftest, "REQUIRE_ALL", True)
    conftest.require(True, "unused")
