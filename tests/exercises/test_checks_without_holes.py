"""Wrong answers that used to pass a check, or got only "largest difference X at index Y": each is refused now,
with a message that names the mistake. Every wrong answer here is built from the package's own functions."""

import numpy as np

from checking import fails
from ekfslam_edu.exercises import ch00_introduction, ch01_motion, ch02_prediction, ch04_update, ch05_initialization
from ekfslam_edu.filter import textbook
from ekfslam_edu.models import measurement, motion


# ------------------------------------------------------------------ inputs changed in place
def test_a_prediction_that_writes_into_its_input_is_refused():
    def in_place(cov, G_xi, G_u_prime, sigma_u):
        cov[...] = ch02_prediction.full_matrix_prediction(cov.copy(), G_xi, G_u_prime, sigma_u)
        return cov
    fails(ch02_prediction.check_predict_covariance, in_place, "changed its input cov in place", "cov.copy()")


def test_an_update_that_writes_into_its_mean_is_refused():
    def in_place(mean, cov, index, z, Q):
        f = textbook.TextbookEKFSLAM.from_state(mean, cov, range((mean.size - 3) // 2), wheelbase=0.3, k=0.0,
                                                k_r=0.0, k_phi=0.0)
        f.update((index - 3) // 2, float(z[0]), float(z[1]), Q=Q)
        mean[...] = f.mean
        return mean, f.cov
    fails(ch04_update.check_update, in_place, "changed its input mean in place")


# ------------------------------------------------------------------ the block-form exercise
def test_the_literal_full_matrix_prediction_is_refused_by_the_block_form_exercise():
    def literal(cov, G_xi, G_u_prime, sigma_u):
        return ch02_prediction.full_matrix_prediction(cov, G_xi, G_u_prime, sigma_u)
    fails(ch02_prediction.check_predict_covariance, literal, "multiplies the whole", "literal G_t Σ G_tᵀ")


# ------------------------------------------------------------------ Jacobian slips named
def _observe_with(change):
    def observe(pose, landmark):
        z_hat, H_nu = measurement.observe(pose, landmark)
        return z_hat, change(H_nu.copy())
    return observe


def _set(H, idx, value):
    H[idx] = value
    return H


def test_h_nu_slips_are_named():
    def landmark_block_transposed(H):
        H[:, 3:] = H[:, 3:].T.copy()
        return H

    def position_block_transposed(H):
        H[:, :2] = H[:, :2].T.copy()
        return H
    check = ch04_update.check_observe
    fails(check, _observe_with(lambda H: _set(H, (1, 2), 1.0)), "∂φ/∂θ = +1")
    fails(check, _observe_with(landmark_block_transposed), "landmark block H_ν[:, 3:] is transposed")
    fails(check, _observe_with(position_block_transposed), "robot-position block H_ν[:, :2] is transposed")
    fails(check, _observe_with(lambda H: H[::-1]), "rows of H_ν are swapped")
    fails(check, _observe_with(lambda H: H * np.array([-1.0, -1.0, 1.0, 1.0, 1.0])), "∂δ/∂(x, y) = −I")


def _step_with(change):
    def step(pose, ds_l, ds_r, b):
        new_pose, G_xi, G_u = motion.odometry_step(pose, ds_l, ds_r, b)
        return new_pose, *change(G_xi.copy(), G_u.copy())
    return step


def test_motion_jacobian_slips_are_named():
    check = ch01_motion.check_odometry_step
    fails(check, _step_with(lambda G, Gu: (2 * np.eye(3) - G, Gu)), "θ column has the wrong signs")
    fails(check, _step_with(lambda G, Gu: (np.eye(3), Gu)), "G_ξ is the identity")
    fails(check, _step_with(lambda G, Gu: (G, Gu * np.array([[1.0], [1.0], [-1.0]]))), "θ row has the wrong signs")


def _inverse_with(change):
    def inverse_observe(pose, r, phi):
        m, G_p, G_z = measurement.inverse_observe(pose, r, phi)
        return m, *change(G_p.copy(), G_z.copy())
    return inverse_observe


def test_initialisation_jacobian_slips_are_named():
    check = ch05_initialization.check_inverse_observe
    fails(check, _inverse_with(lambda Gp, Gz: (Gp * np.array([1.0, 1.0, -1.0]), Gz)), "θ column has the wrong signs")
    fails(check, _inverse_with(lambda Gp, Gz: (np.column_stack([np.eye(2), np.zeros(2)]), Gz)),
          "θ column of G_p is zero")
    fails(check, _inverse_with(lambda Gp, Gz: (Gp, Gz * np.array([1.0, -1.0]))), "φ column has the wrong signs")


# ------------------------------------------------------------------ the SymPy exercise refuses what SymPy did not derive
def test_the_symbolic_exercise_refuses_numbers_typed_in_and_foreign_symbols():
    import sympy as sp                                        # here, not at the top: only this test needs SymPy

    from ekfslam_edu.exercises import ch05_symbolic

    def typed_in(x, y, theta, r, phi):
        _, G_p, G_z = measurement.inverse_observe(np.array([0.0, 0.0, 0.0]), 1.0, 0.0)
        return sp.Matrix(G_p), sp.Matrix(G_z)

    def own_symbols(x, y, theta, r, phi):
        t = sp.Symbol("t")
        return sp.Matrix([[1, 0, t], [0, 1, t]]), sp.Matrix([[t, t], [t, t]])

    def numpy_arrays(x, y, theta, r, phi):
        return measurement.inverse_observe(np.array([0.0, 0.0, 0.0]), 1.0, 0.0)[1:]

    fails(ch05_symbolic.check_symbolic_jacobians, typed_in, "hold plain numbers")
    fails(ch05_symbolic.check_symbolic_jacobians, own_symbols, "symbols other than the five", "t")
    fails(ch05_symbolic.check_symbolic_jacobians, numpy_arrays, "must be a SymPy Matrix")


def test_kalman_1d_slips_that_got_only_a_difference_are_named():
    def gain_from_old_P(x, P, u, z, q, r):
        x_new, P_new, _ = ch00_introduction.kalman_1d(np.array([u]), np.array([z]), q, r, x0=x, P0=P)
        return float(x_new[0]), float(P_new[0]), P / (P + r)
    fails(ch00_introduction.check_kf_1d_step, gain_from_old_P, "from the old P")
