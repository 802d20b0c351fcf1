"""Schedule, plans and samplers: the engine's numbers, and oracles that must recover x0."""
import numpy as np
import pytest
import torch

from duethoi_train import diffusion


def bits(values):
    return [int(v) for v in np.asarray(values, dtype=np.float32).view(np.uint32).ravel()]


def test_cosine_schedule_matches_the_engine():
    ab = diffusion.cosine_alphas_cumprod(1000)
    # Printed by the engine's Schedule::cosine(1000) (float64). Both sides call the C library's
    # cos, whose last bit may differ between its FMA and plain variants (picked per CPU): allow a
    # few float64 ulps (the float32 plan tables below stay exact).
    assert ab[0] == pytest.approx(0.999958715775178, rel=1e-15)
    assert ab[500] == pytest.approx(0.49228517244880304, rel=1e-14)
    assert ab[999] == pytest.approx(2.4287669070348567e-9, rel=1e-12)
    assert np.all(np.diff(ab) < 0)
    with pytest.raises(ValueError):
        diffusion.cosine_alphas_cumprod(0)


def test_plan_tables_match_the_engine_bit_for_bit():
    """Bits of SamplingPlan::table() printed by the engine."""
    ddim = diffusion.SamplingPlan.ddim(diffusion.cosine_alphas_cumprod(1000), 4)
    assert ddim.timesteps == (999, 666, 333, 0)
    assert bits(ddim.coefficients) == [
        0x3EFDEC10, 0x3F5E4AF8, 0, 0, 0x3F123C7E, 0x3F15C1A7, 0, 0,
        0x3F7D3496, 0x3C4F3E56, 0, 0, 0x3F800000, 0, 0, 0,
    ]
    ddpm = diffusion.SamplingPlan.ddpm(diffusion.cosine_alphas_cumprod(3))
    assert ddpm.timesteps == (2, 1, 0)
    assert bits(ddpm.coefficients) == [
        0x3EFDFBBE, 0x3CC34232, 0x3F5E24A1, 0, 0x3F43AC19, 0x3E493DFE, 0x3EF47BBC, 0, 0x3F800000, 0, 0, 0,
    ]


def test_ddim_timesteps_round_half_away_and_dedup():
    assert diffusion.ddim_timesteps(1000, 1) == [999]
    assert diffusion.ddim_timesteps(6, 3) == [5, 3, 0]  # 2.5 rounds to 3 (Python's round() gives 2)
    assert diffusion.ddim_timesteps(3, 3) == [2, 1, 0]
    assert len(diffusion.ddim_timesteps(1000, 50)) == 50
    for bad in (0, 1001):
        with pytest.raises(ValueError):
            diffusion.ddim_timesteps(1000, bad)


def test_every_plan_ends_on_the_clean_estimate():
    ab = diffusion.cosine_alphas_cumprod(1000)
    for plan in (diffusion.SamplingPlan.ddpm(ab), diffusion.SamplingPlan.ddim(ab, 50), diffusion.SamplingPlan.ddim(ab, 1)):
        assert plan.timesteps[0] == 999
        np.testing.assert_allclose(plan.coefficients[-1], [1, 0, 0, 0], atol=1e-6)
        assert plan.coefficients[-1][2] == 0


def test_ddpm_posterior_mean_is_unbiased_in_x0():
    ab = diffusion.cosine_alphas_cumprod(1000)
    plan = diffusion.SamplingPlan.ddpm(ab)
    for i in (0, 500, 998):
        t = plan.timesteps[i]
        a, b = (float(c) for c in plan.coefficients[i][:2])
        assert abs(a + b * np.sqrt(ab[t]) - np.sqrt(ab[t - 1])) < 1e-5


@pytest.mark.parametrize("make_plan,schedule", [
    (lambda ab: diffusion.SamplingPlan.ddim(ab, 4), 1000),
    (lambda ab: diffusion.SamplingPlan.ddim(ab, 1), 1000),
    (diffusion.SamplingPlan.ddpm, 20),
])
def test_sampling_with_an_oracle_recovers_x0(make_plan, schedule):
    g = torch.Generator().manual_seed(0)
    x0 = torch.randn(2, 5, 7, generator=g, dtype=torch.float64)
    plan = make_plan(diffusion.cosine_alphas_cumprod(schedule))
    x_T = diffusion.initial_noise(x0.shape, 3).double()
    trace = diffusion.sample(lambda x, t: x0, x_T, plan, seed=3)
    assert len(trace.x) == len(plan)
    torch.testing.assert_close(trace.x[-1], x0, rtol=1e-6, atol=1e-6)


def test_ddim_with_a_consistent_oracle_stays_on_the_forward_trajectory():
    """If x_t = √ᾱ x0 + √(1−ᾱ) ε, a DDIM step with the true x0 lands on √ᾱ_prev x0 + √(1−ᾱ_prev) ε."""
    ab = diffusion.cosine_alphas_cumprod(1000)
    plan = diffusion.SamplingPlan.ddim(ab, 4)
    g = torch.Generator().manual_seed(1)
    x0, eps = torch.randn(3, 4, generator=g, dtype=torch.float64), torch.randn(3, 4, generator=g, dtype=torch.float64)
    x_T = diffusion.q_sample(x0, torch.full((3,), 999), eps, ab)
    trace = diffusion.sample(lambda x, t: x0, x_T, plan, seed=0)
    want = diffusion.q_sample(x0, torch.full((3,), plan.timesteps[1]), eps, ab)
    torch.testing.assert_close(trace.x[0], want, rtol=1e-5, atol=1e-5)  # float32 coefficients


def test_ddpm_steps_add_the_engine_noise_of_their_step_index():
    ab = diffusion.cosine_alphas_cumprod(3)
    plan = diffusion.SamplingPlan.ddpm(ab)
    x_T = torch.zeros(2, 3, dtype=torch.float64)
    trace = diffusion.sample(lambda x, t: torch.zeros_like(x), x_T, plan, seed=5)
    sigma0 = float(plan.coefficients[0][2])
    torch.testing.assert_close(trace.x[0], sigma0 * diffusion.step_noise((2, 3), 5, 0).double())


def test_guidance_formula():
    c, u = torch.tensor([2.0]), torch.tensor([1.0])
    assert diffusion.guided(c, u, 2.0).item() == 3.0 and diffusion.guided(c, u, 0.0).item() == 1.0
