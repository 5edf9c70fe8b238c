"""Eq. 44 against the symmetric form of eq. 43 (the quadratic form that V' is bounded by)."""

from __future__ import annotations

import numpy as np
import pytest

from robots import analysis as an
from robots.types import Gains
from runtime.topology import Graph, preset_edges


def _matrices(c: an.GainCondition, N: int, gains: Gains, ko: float) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 43 as printed (non-symmetric) and its symmetric form, at observer gain ko."""
    k1, k2 = gains.centroid, gains.formation
    rho1 = np.sqrt(N) * k1 + an.nu2(N) * an.nu2_prime(N) * k2
    rho2 = N * an.nu2(N) * rho1
    a = ko * c.lambda_Qm - 4 * c.lambda_PM * N**2 * c.k_c
    printed = np.array([[a, -rho1 / 2, -rho1 / 2], [-rho1 / 2, k1, 0], [-rho2 / 2, 0, k2]])
    sym = np.array([[a, -rho1 / 2, -rho2 / 2], [-rho1 / 2, k1, 0], [-rho2 / 2, 0, k2]])
    return printed, sym


@pytest.mark.parametrize(("k1", "k2"), [(0.5, 0.5), (0.1, 1.0), (1.0, 0.1)])
def test_eq44_is_the_printed_determinant_and_the_symmetric_bound_is_positive_definiteness(k1, k2) -> None:
    N = 5
    gains = Gains(observer=0.6, centroid=k1, formation=k2)
    L = Graph(N, preset_edges("ring", N), "ring").laplacian()
    c = an.lyapunov_condition(L, gains, 2, "saturated")
    assert c.equation == "44"
    sym_ko = c.required_ko_symmetric
    assert sym_ko is not None
    # Eq. 44 is where the printed matrix's determinant changes sign.
    for ko, sign in ((c.required_ko * 0.999, -1), (c.required_ko * 1.001, 1)):
        printed, _ = _matrices(c, N, gains, ko)
        assert np.sign(np.linalg.det(printed)) == sign
    # The symmetric form is positive definite exactly above required_ko_symmetric.
    for ko, pd in ((sym_ko * 0.999, False), (sym_ko * 1.001, True)):
        _, sym = _matrices(c, N, gains, ko)
        assert (np.linalg.eigvalsh(sym).min() > 0) == pd
    # rho_2c = N nu_2 rho_1c > rho_1c: the symmetric condition is the stricter one, so
    # gains that meet eq. 44 as printed can leave the quadratic form indefinite.
    assert sym_ko > c.required_ko
    _, sym = _matrices(c, N, gains, c.required_ko * 1.001)
    assert np.linalg.eigvalsh(sym).min() < 0


def test_the_report_prints_both_forms_of_eq44() -> None:
    N = 5
    gains = Gains(observer=0.6, centroid=0.5, formation=0.5)
    g = Graph(N, preset_edges("ring", N), "ring")
    reports = an.analyse_schedule([(0.0, 10.0, g)], gains, 0.3, 2, "scaled")
    (line,) = an.format_report(reports)
    c = reports[0].condition
    assert f"requires k_o > {c.required_ko:.4g}" in line
    assert f"eq. 43 symmetric form: k_o > {c.required_ko_symmetric:.4g}, not met" in line
    unsat = an.analyse_schedule([(0.0, 10.0, g)], gains, 0.3, 2, "unsaturated")
    assert unsat[0].condition.required_ko_symmetric is None
    assert "symmetric" not in an.format_report(unsat)[0]
