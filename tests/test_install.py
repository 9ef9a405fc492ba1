"""Where an installed copy lets numba cache its compiled kernels."""

from __future__ import annotations

import os
from pathlib import Path

import simsched


def test_an_installed_copy_caches_numba_kernels_in_the_user_cache(monkeypatch, tmp_path):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    simsched._numba_cache_outside_site_packages(Path("/checkout/simsched"))
    assert "NUMBA_CACHE_DIR" not in os.environ  # a checkout keeps numba's default
    simsched._numba_cache_outside_site_packages(
        Path("/env/lib/python3.11/site-packages/simsched"))
    assert os.environ["NUMBA_CACHE_DIR"] == str(tmp_path / "simsched" / "numba")


def test_a_numba_cache_dir_the_user_set_wins(monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", "/mine")
    simsched._numba_cache_outside_site_packages(
        Path("/env/lib/python3.11/site-packages/simsched"))
    assert os.environ["NUMBA_CACHE_DIR"] == "/mine"
