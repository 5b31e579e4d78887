"""Typed configs of the fitting stages (camera fit, temporal smoothing, clip identity)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class CameraConfig:
    """Rigid perspective camera fit to the 2D landmarks (see hdtf3d.fitting.camera).

    focal_mode: "estimate" (default) fits one focal length for the clip (joint robust refinement of
        the focal + the poses of ``focal_frames`` frames); "fov" fixes it from ``fov_deg``.
    fov_deg: horizontal field of view in degrees; the focal in "fov" mode and the starting value of
        the estimate (default 30, a typical talking-head framing).
    fov_range_deg: (min, max) horizontal field of view bounding the estimated focal (default 8..90).
    principal_point: (cx, cy) in pixels, or None (default) for the image centre (w/2, h/2).
    focal_frames: how many valid frames, evenly spread over the clip, the focal estimate uses (40).
    copies_at_max: pycolmap's RANSAC has no per-point weights: a landmark of the maximum weight is fed
        this many times, lighter ones proportionally fewer (rounded; 0 copies = dropped). Default 2
        gives mesh 2, face oval 1, iris 0 copies with ``mediapipe_landmark_weights``. The LM
        refinements use the weights exactly (points of weight 0 are unused everywhere).
    robust_scale_px: scale in pixels of the Cauchy loss of every refinement (default 2.0).
    max_iterations: Levenberg-Marquardt iterations per frame at most (default 12). With a few px of
        model mismatch the robust cost converges linearly; past ~10 iterations the pose moves by
        well under the per-frame noise (measured on the HDTF demo clip).
    ransac_max_error_px: RANSAC inlier threshold in pixels (default 12.0, pycolmap's default).
    ransac_seed: RANSAC random seed, fixed for deterministic shards (default 0).
    ransac_max_trials: RANSAC trials at most (default 1000; pycolmap's 10000 costs ~0.15 s on a
        frame no pose explains, and a face with >= 30 % inliers needs far fewer minimal samples).
    max_warm_gap_frames: a frame over the residual gate is first re-refined from the nearest earlier
        good frame's pose when that is at most this many frames back (default 5); then RANSAC PnP
        (tracking-loss recovery).
    residual_gate: a frame's fit is ok only if its RMS residual is at most this fraction of the
        diagonal of its landmarks' 2D bounding box (default 0.05, i.e. 15 px for a 300 px face).
    min_points: fewer usable landmarks than this and the frame is not fitted (default 12).
    """

    focal_mode: Literal["estimate", "fov"] = "estimate"
    fov_deg: float = 30.0
    fov_range_deg: tuple[float, float] = (8.0, 90.0)
    principal_point: tuple[float, float] | None = None
    focal_frames: int = 40
    copies_at_max: int = 2
    robust_scale_px: float = 2.0
    max_iterations: int = 12
    ransac_max_error_px: float = 12.0
    ransac_seed: int = 0
    ransac_max_trials: int = 1000
    max_warm_gap_frames: int = 5
    residual_gate: float = 0.05
    min_points: int = 12


@dataclass(frozen=True)
class KalmanGroupConfig:
    """Constant-velocity Kalman filter + RTS smoother of one parameter group (hdtf3d.fitting.kalman).

    Each dimension has the state [x, dx/dt] driven by continuous white-noise acceleration.

    process_std: square root of the acceleration noise spectral density, units / s^1.5; one value
        or one per dimension. ``cv_process_std(measurement_std, response_s)`` derives it from a
        response time.
    measurement_std: per-frame measurement noise std, units; one value or one per dimension.
    gate_sigma: Mahalanobis outlier gate of a frame's innovation, expressed as the two-sided
        Gaussian sigma of equal tail probability for the group's chi-square with D dof; a gated
        measurement is skipped and flagged. 0 disables gating (default 5).
    max_consecutive_gated: after this many consecutive gated frames the next measurement is
        accepted, so a genuine jump re-anchors the filter (default 3).
    max_gap_frames: runs of frames without a usable measurement of at most this length are
        filled by the smoother and flagged; longer runs stay NaN, and the filter restarts after
        them (default 12, about 0.5 s at 25 fps).
    """

    process_std: float | tuple[float, ...]
    measurement_std: float | tuple[float, ...]
    gate_sigma: float = 5.0
    max_consecutive_gated: int = 3
    max_gap_frames: int = 12


@dataclass(frozen=True)
class IdentityConfig:
    """Per-clip identity (shape, albedo, light) from per-frame estimates (hdtf3d.fitting.identity).

    min_weight: frames whose weight (e.g. landmark confidence) is below this are not used
        (default 0.5).
    """

    min_weight: float = 0.5


@dataclass(frozen=True)
class ExpressionFitConfig:
    """Fit of expression, jaw, eye poses and clip shape to the 2D landmarks (hdtf3d.fitting.expression_fit).

    enabled: run the fit (default True). False reproduces the encoder-only pipeline exactly
        (expression and jaw from the encoders, eye poses zero, shape = the encoders' clip median).
    prior_mean: what the Tikhonov priors pull towards: "auto" (default) the encoders' smoothed
        output when they are real weights, zero when they are demo weights or not run; "encoder";
        "zero". The shard metadata records the mode used.
    lam_expression: prior weight per unit^2 of an expression coefficient (default 1e-3), in mm^2
        of mean landmark error (the data term is the weighted mean squared landmark error in mm).
    lam_jaw: prior weight per rad^2 of jaw rotation (default 1.0).
    lam_eyes: prior weight per rad^2 of each eye's rotation (default 0.02; the 10 iris landmarks are ~2 %
        of the data term, so a stronger prior would shrink the gaze).
    lam_shape: prior weight per unit^2 of a shape coefficient, per frame used (default 1e-3).
    robust_scale_mm: scale of the Cauchy loss on each landmark's error, mm on the face (3.0).
    iterations: Levenberg-Marquardt iterations per shape round at most (default 2: on the three shared
        clips the lip figures are those of 3, 5 or 10 iterations to 0.01 %; frames stop earlier once
        the cost stops decreasing).
    frame_iterations: LM iterations of the fit of every frame after the shape solve (default 1: its
        camera is smoothed and its expression, jaw and eyes re-fitted under the smoothed camera
        (``refit_iterations``); a second iteration lowered the final cost by 1.4-2.5 % on the shared
        clips and moved no lip or all-landmark figure by more than 0.005 % of the face width).
    refit_iterations: LM iterations of the re-fit under the smoothed camera (default 2; it starts
        from the per-frame fit).
    shape_rounds: rounds of (per-frame fit, clip-shape Gauss-Newton step) on ``shape_frames``
        frames before every frame is fitted with the final shape (default 2; 0 keeps the prior mean).
    shape_frames: frames, evenly spread over the fitted ones, that the shape solve uses (16: on the three
        shared clips the lip and all-landmark figures are those of 24 or 32 frames to 0.01 % of the
        face width, at half the fixed per-clip cost).
    iris_weight: weight of the 10 iris landmarks, which drive the eye poses (default 1.0; the face
        oval keeps the camera fit's 0.5).
    inner_lip_weight: weight of the 20 inner-lip landmarks (default 2.0, twice a mesh landmark: the
        same 2:1 step as mesh vs face oval). Where the face model's lips cannot match both lip contours
        (a lip shape outside its shape basis), the weights decide where that error goes; the inner
        contour is the mouth opening the dataset is for. (With the demo model's mouth shape fields,
        1.0 raises the inner-lip error by ~0.05 % of the face width on the shared clips and leaves the
        all-landmark error unchanged.)
    response_s: response time (s) of the constant-velocity RTS smoother of the fitted expression and
        jaw (default 0.03: lip motion at 25-30 fps survives, frame-to-frame jitter is damped). No
        outlier gate: the robust fit already discounts bad landmarks.
    eye_response_s: the same for the eye poses (default 0.05).
    """

    enabled: bool = True
    prior_mean: Literal["auto", "encoder", "zero"] = "auto"
    lam_expression: float = 1e-3
    lam_jaw: float = 1.0
    lam_eyes: float = 0.02
    lam_shape: float = 1e-3
    robust_scale_mm: float = 3.0
    iterations: int = 2
    frame_iterations: int = 1
    refit_iterations: int = 2
    shape_rounds: int = 2
    shape_frames: int = 16
    iris_weight: float = 1.0
    inner_lip_weight: float = 2.0
    response_s: float = 0.03
    eye_response_s: float = 0.05
