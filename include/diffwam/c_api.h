/*
 * diffwam-exec core: the one plain-C boundary that Python (ctypes) and other languages see.
 *
 * Conventions (docs/DESIGN.md: frames, timestamps and the equations cited here):
 *  - A pose is a 4x4 homogeneous transform, 16 contiguous row-major float64 values.
 *    T_a_b maps coordinates in frame b into frame a: x_a = R_a_b x_b + p_a_b.
 *  - A batch of n poses is n*16 contiguous values, pose after pose.
 *  - A rotation matrix is 9 row-major values; a quaternion is Hamilton (w, x, y, z).
 *  - Frames: camera C is RDF (x right, y down, z forward), body B is FRD, world W is local NED.
 *  - Times are float64 seconds on the executor's monotonic clock.
 *
 * Every function returns an int status: DWM_OK (0) or a negative dwm_status. On failure
 * dwm_last_error() returns a message for the calling thread and no output has been written
 * (outputs are only written once every input has been validated). No C++ exception, abort
 * or NaN leaves the library.
 */
#ifndef DIFFWAM_C_API_H
#define DIFFWAM_C_API_H

#include <stddef.h>
#include <stdint.h>

#if defined(_WIN32)
#define DWM_API __declspec(dllexport)
#else
#define DWM_API __attribute__((visibility("default")))
#endif

#ifdef __cplusplus
extern "C" {
#endif

/* Bumped whenever a signature or a status value changes (7: dwm_transition_default_settings,
 * and an overflowing dwm_propagate_state is DWM_E_OVERFLOW). */
#define DWM_ABI_VERSION 7

typedef enum dwm_status {
  DWM_OK = 0,
  DWM_E_NULL_POINTER = -1,     /* a required pointer argument was NULL */
  DWM_E_INVALID_SIZE = -2,     /* a count or length is zero, too large or inconsistent */
  DWM_E_NON_FINITE = -3,       /* NaN or Inf in an input */
  DWM_E_NOT_ROTATION = -4,     /* not orthonormal within tolerance, det != +1, or bad 4x4 bottom row */
  DWM_E_NOT_INCREASING = -5,   /* timestamps not strictly increasing */
  DWM_E_OUT_OF_RANGE = -6,     /* a time outside the pose history (beyond its tolerance) */
  DWM_E_INVALID_ARGUMENT = -7, /* any other argument outside its documented domain */
  DWM_E_EMPTY = -8,            /* a query on an empty container */
  DWM_E_DISCONTINUOUS = -9,    /* a join whose position, velocity, acceleration or yaw jumps */
  DWM_E_INFEASIBLE = -10,      /* a QP (a transition) whose constraints cannot all hold */
  DWM_E_NOT_CONVERGED = -11,   /* a QP that did not finish within its iteration limit */
  DWM_E_NOT_CONVEX = -12,      /* a QP whose P is not positive definite */
  DWM_E_OVERFLOW = -13,        /* finite inputs whose result (or a step to it) is beyond float64:
                                  magnitudes near 1e308 or 1e-308; no output is written */
  DWM_E_INTERNAL = -100        /* an unexpected failure inside the core (a bug): please report */
} dwm_status;

/* Default tolerance of the rotation checks: max |R^T R - I| entry, and |bottom row - (0,0,0,1)|.
 * Loose enough for rotations produced in float32 (a network's Gram-Schmidt output). */
#define DWM_ROTATION_TOLERANCE 1e-6

/* Largest translation component (m) a pose may have: keeps every product of poses finite.
 * Larger is DWM_E_INVALID_ARGUMENT. */
#define DWM_MAX_TRANSLATION_M 1e7

/* Message describing the last failed call on this thread ("" if none failed yet). The pointer
 * stays valid until the next failing call on the same thread. */
DWM_API const char* dwm_last_error(void);
/* Name of a status value, e.g. "DWM_E_NON_FINITE"; "unknown status" for others. */
DWM_API const char* dwm_status_name(int status);
DWM_API int dwm_abi_version(void);
DWM_API const char* dwm_version(void);
/* Does nothing and returns DWM_OK; for measuring the cost of a foreign call. */
DWM_API int dwm_noop(void);
/* Does nothing with three pose arrays; for measuring argument passing. Only checks for NULL. */
DWM_API int dwm_noop3(const double* a, const double* b, double* out);

/* ---- SO(3) / SE(3) ---------------------------------------------------------------------- */

/* DWM_OK if each of the n poses in T (n*16 values) is finite, its rotation orthonormal within
 * `tolerance` with det +1, its bottom row (0,0,0,1) within `tolerance` and its translation within
 * DWM_MAX_TRANSLATION_M; otherwise the status of
 * the first failing check, and the message names the pose's index. 1 <= n <= 2^24;
 * tolerance must be finite and in (0, 0.1]. */
DWM_API int dwm_se3_check(const double* T, size_t n, double tolerance);
/* T_a_c = T_a_b * T_b_c. Inputs are checked with DWM_ROTATION_TOLERANCE. out may alias an input. */
DWM_API int dwm_se3_compose(const double* T_a_b, const double* T_b_c, double* T_a_c);
/* T_b_a = (T_a_b)^-1 = (R^T, -R^T p). */
DWM_API int dwm_se3_inverse(const double* T_a_b, double* T_b_a);
/* Geodesic interpolation: rotation R0 Exp(alpha Log(R0^T R1)) (slerp on the shorter arc),
 * translation (1-alpha) p0 + alpha p1. alpha in [0, 1]; no extrapolation. */
DWM_API int dwm_se3_interpolate(const double* T0, const double* T1, double alpha, double* T_out);
/* R (9 values) from a quaternion (w, x, y, z), normalised first; a zero or non-finite quaternion
 * is an error. */
DWM_API int dwm_so3_from_quaternion(const double* q_wxyz, double* R);
/* Unit quaternion (w, x, y, z) with w >= 0 from a rotation matrix (checked). */
DWM_API int dwm_so3_to_quaternion(const double* R, double* q_wxyz);
/* Yaw (rad, in (-pi, pi]) of a body FRD frame in world NED from the pose's rotation:
 * atan2(R[1][0], R[0][0]) of the ZYX (yaw-pitch-roll) decomposition. */
DWM_API int dwm_se3_yaw_ned(const double* T_w_b, double* yaw_rad);

/* ---- Pose history ------------------------------------------------------------------------- */

/* Timestamped world-frame body poses W_T_B(t), queried by interpolation. Not thread-safe: one
 * handle is used from one thread at a time. */
typedef struct dwm_pose_history dwm_pose_history;

/* capacity: samples kept (the oldest is dropped when full), >= 2.
 * tolerance_s: how far (s) a query may lie before the oldest or after the newest sample; such a
 * query returns that end sample (no extrapolation). finite, >= 0. */
DWM_API int dwm_pose_history_create(size_t capacity, double tolerance_s, dwm_pose_history** out);
/* Accepts NULL. */
DWM_API void dwm_pose_history_destroy(dwm_pose_history* history);
/* Appends n samples: t_s (n values) strictly increasing and after the newest sample, T_w_b
 * (n*16 values) valid poses. All or nothing: on any failure the history is unchanged. */
DWM_API int dwm_pose_history_push(dwm_pose_history* history, const double* t_s, const double* T_w_b,
                                  size_t n);
/* W_T_B at time t_s, interpolated between the bracketing samples. */
DWM_API int dwm_pose_history_at(const dwm_pose_history* history, double t_s, double* T_w_b);
DWM_API int dwm_pose_history_size(const dwm_pose_history* history, size_t* n);
/* Times of the oldest and newest samples; DWM_E_EMPTY when empty. */
DWM_API int dwm_pose_history_span(const dwm_pose_history* history, double* t_oldest_s,
                                  double* t_newest_s);
DWM_API int dwm_pose_history_clear(dwm_pose_history* history);

/* ---- Capture-time lifting (paper eq:world_transform, eq:body_transform) -------------------- */

/* Lifts a proposal of n camera poses Cn_T_Ck (n*16 values, the first the identity within
 * DWM_ROTATION_TOLERANCE) predicted from an image captured at t_n:
 *   W_T_Cn  = W_T_B(t_n) B_T_C
 *   W_T_Ck  = W_T_Cn Cn_T_Ck                       -> T_w_ck  (n*16)
 *   W_T_Bk  = W_T_Ck (B_T_C)^-1                    -> T_w_bk  (n*16)
 *   yaw_k   = yaw of W_T_Bk in NED                  -> yaw_ned (n)
 * T_w_b_capture is the body pose at the capture time (from the pose history), T_b_c the
 * camera-to-body extrinsic. 1 <= n <= 4096. Outputs must not alias inputs. */
DWM_API int dwm_lift_proposal(const double* T_w_b_capture, const double* T_b_c,
                              const double* T_cn_ck, size_t n, double* T_w_ck, double* T_w_bk,
                              double* yaw_ned);

/* A lifter for one camera mounting: B_T_C (16 values) validated and inverted once. */
typedef struct dwm_lifter dwm_lifter;
DWM_API int dwm_lifter_create(const double* T_b_c, dwm_lifter** out);
/* Accepts NULL. */
DWM_API void dwm_lifter_destroy(dwm_lifter* lifter);
/* As dwm_lift_proposal with the lifter's extrinsic; the outputs in one block `out` of n * 33
 * values: n poses W_T_Ck (n*16), then n poses W_T_Bk (n*16), then n yaws. */
DWM_API int dwm_lifter_lift(const dwm_lifter* lifter, const double* T_w_b_capture, const double* T_cn_ck, size_t n,
                            double* out);

/* ---- Reference trajectories ----------------------------------------------------------------- */

/* A reference: piecewise polynomials in absolute time (s, executor clock) for north, east, down
 * (m, NED) and unwrapped yaw (rad). Immutable once made; not tied to a thread. */
typedef struct dwm_reference dwm_reference;

#define DWM_REFERENCE_AXES 4   /* north, east, down, yaw */
#define DWM_MAX_DEGREE 7
#define DWM_COEFFICIENTS 8     /* DWM_MAX_DEGREE + 1, ascending powers of (t - segment start) */
/* One evaluated sample: p[3] v[3] a[3] j[3] (NED; m, m/s, m/s^2, m/s^3), yaw (rad, wrapped to
 * (-pi, pi]), yaw rate (rad/s). */
#define DWM_SAMPLE_SIZE 14
/* Largest n of dwm_pose_history_push and the *_many evaluations; beyond it DWM_E_INVALID_SIZE
 * before anything is read. */
#define DWM_MAX_BATCH (1u << 24)

/* Largest jumps a join may have and still count as continuous (each >= 0; +INFINITY skips that check). */
typedef struct dwm_continuity_tolerance {
  double position_m;
  double velocity_m_s;
  double acceleration_m_s2;
  double yaw_rad;
  double yaw_rate_rad_s;
} dwm_continuity_tolerance;

/* From explicit polynomials: knots_s (n_segments + 1, strictly increasing) and coefficients
 * (n_segments * DWM_REFERENCE_AXES * DWM_COEFFICIENTS, segment-major, then axis). */
DWM_API int dwm_reference_create(const double* knots_s, size_t n_segments, const double* coefficients,
                                 dwm_reference** out);
/* C2 cubic spline through n >= 2 samples (t_s strictly increasing, p_ned n*3, yaw_rad n), with
 * not-a-knot end conditions; yaw is unwrapped across +-pi first. */
DWM_API int dwm_reference_create_cubic_spline(const double* t_s, const double* p_ned,
                                              const double* yaw_rad, size_t n, dwm_reference** out);
/* Accepts NULL. */
DWM_API void dwm_reference_destroy(dwm_reference* reference);
/* Start and expiry (s): the reference is defined on [start, expiry] only. */
DWM_API int dwm_reference_span(const dwm_reference* reference, double* start_s, double* expiry_s);
DWM_API int dwm_reference_segment_count(const dwm_reference* reference, size_t* n_segments);
/* Copies the knots and coefficients (as for dwm_reference_create) out; knots_length must be
 * n_segments + 1 and coefficients_length n_segments * DWM_REFERENCE_AXES * DWM_COEFFICIENTS. */
DWM_API int dwm_reference_coefficients(const dwm_reference* reference, double* knots_s,
                                       size_t knots_length, double* coefficients,
                                       size_t coefficients_length);
/* One sample (DWM_SAMPLE_SIZE values) at t_s in [start, expiry]. */
DWM_API int dwm_reference_evaluate(const dwm_reference* reference, double t_s, double* sample);
/* n samples (n * DWM_SAMPLE_SIZE values) at the times t_s (n values, any order). */
DWM_API int dwm_reference_evaluate_many(const dwm_reference* reference, const double* t_s, size_t n,
                                        double* samples);
/* The same path speed_factor (> 0) times faster from the same start. */
DWM_API int dwm_reference_retime(const dwm_reference* reference, double speed_factor,
                                 dwm_reference** out);
/* first then second, which must start where first expires and join it within `tolerance`;
 * otherwise DWM_E_DISCONTINUOUS and a message naming the derivative and the jump. */
DWM_API int dwm_reference_concatenate(const dwm_reference* first, const dwm_reference* second,
                                      const dwm_continuity_tolerance* tolerance, dwm_reference** out);

/* The same motion dt_s later. */
DWM_API int dwm_reference_shift(const dwm_reference* reference, double dt_s, dwm_reference** out);
/* The part on [from_s, to_s] (inside the span, from_s < to_s). */
DWM_API int dwm_reference_slice(const dwm_reference* reference, double from_s, double to_s, dwm_reference** out);
/* Value (yaw unwrapped), first, second and third derivative of one axis (0..3) at t_s: 4 values. */
DWM_API int dwm_reference_axis_derivatives(const dwm_reference* reference, double t_s, int axis, double* out);
/* The same at n times (t_s, n values): out holds n * 4 values; every time is checked first. */
DWM_API int dwm_reference_axis_derivatives_many(const dwm_reference* reference, const double* t_s, size_t n,
                                                int axis, double* out);
/* Exact extremes over the whole span: peaks (12 values) the largest |velocity| of north, east,
 * down, yaw, then |acceleration|, then |jerk| (m/s, m/s^2, m/s^3; rad/s ...); down_range_m (2
 * values) the smallest and largest NED down (m). Found at each polynomial piece's ends and at the
 * real roots of the next derivative, so no peak between samples is missed. */
DWM_API int dwm_reference_extrema(const dwm_reference* reference, double* peaks, double* down_range_m);

/* ---- State propagation Phi (paper eq:prospective_state) ------------------------------------ */

/* Per-axis tracking-error dynamics de/dt = A e + (0, 0, w), e = (p - p_ref, v - v_ref, a - a_ref),
 * w white jerk noise of PSD q (m^2/s^5). Axes north, east, down; A row-major. */
typedef struct dwm_tracking_model {
  double error_dynamics[3][9];
  double jerk_noise_psd[3];
} dwm_tracking_model;

/* The default family: second-order loop (omega rad/s, zeta) reached through a first-order
 * acceleration lag (s): de_a/dt = (-omega^2 e_p - 2 zeta omega e_v - e_a) / lag. 3 values each. */
DWM_API int dwm_tracking_model_second_order(const double* omega_rad_s, const double* zeta,
                                            const double* accel_lag_s, const double* jerk_noise_psd,
                                            dwm_tracking_model* out);
/* s_out = committed(t_s + horizon) + expm(A horizon) (s - committed(t_s)), per axis, and
 * P_out = F P F^T + Q(horizon). s: 9 values (p, v, a in NED), P: 81 (row-major, symmetric).
 * t_s and t_s + horizon_s must lie in the committed reference; horizon_s >= 0. A model whose
 * propagation leaves float64 over the horizon (an unstable one) is DWM_E_OVERFLOW. */
DWM_API int dwm_propagate_state(const dwm_reference* committed, const dwm_tracking_model* model,
                                double t_s, const double* s, const double* P, double horizon_s,
                                double* s_out, double* P_out);

/* ---- Dense QP and the transition (paper sec:handoff, eq:handoff_continuity) ---------------- */

/* minimise 1/2 x^T P x + q^T x  s.t.  A_eq x = b_eq,  l_in <= A_in x <= u_in, by a dual active-set
 * method (Goldfarb-Idnani). Matrices row-major; P (n*n) symmetric positive definite; l_in may hold
 * -INFINITY and u_in +INFINITY; with m_eq or m_in 0 their pointers may be NULL.
 * Unlike other calls, `x` and `info` are written also when the status is DWM_E_INFEASIBLE,
 * DWM_E_NOT_CONVERGED or DWM_E_NOT_CONVEX, so the caller can see the last iterate's residuals. */
#define DWM_QP_NOT_RUN (-1)  /* dwm_transition_info.status when the arguments were refused */
#define DWM_QP_SOLVED 0
#define DWM_QP_INFEASIBLE 1
#define DWM_QP_MAX_ITERATIONS 2
#define DWM_QP_NOT_CONVEX 3
typedef struct dwm_qp_settings {
  int max_iterations;           /* e.g. 500 */
  double feasibility_tolerance; /* relative, e.g. 1e-9 */
} dwm_qp_settings;
typedef struct dwm_qp_info {
  int status;                   /* DWM_QP_... */
  int iterations;
  double objective;
  double max_violation;         /* largest absolute constraint violation at x */
} dwm_qp_info;
/* settings may be NULL for the defaults (500 iterations, 1e-9). */
DWM_API int dwm_qp_solve(size_t n, const double* P, const double* q, size_t m_eq, const double* A_eq,
                         const double* b_eq, size_t m_in, const double* A_in, const double* l_in,
                         const double* u_in, const dwm_qp_settings* settings, double* x, dwm_qp_info* info);

/* A transition leaves `committed` at t_h and joins `proposal` (already shifted in time so the
 * retained part starts at t_h + duration) at t_h + duration, one septic per axis (north, east,
 * down, yaw) found by a QP: least jerk plus `tracking_weight` times the distance to a smooth
 * blend from committed to proposal, with p, v (and a) continuous at both ends and |v|, |a|, |j|
 * within the limits at `bound_samples` evenly spaced points. */
#define DWM_TRANSITION_COEFFICIENTS 8
typedef struct dwm_transition_settings {
  double max_velocity[4];       /* north, east, down (m/s), yaw (rad/s) */
  double max_acceleration[4];
  double max_jerk[4];
  double tracking_weight;       /* > 0, 1/s^6 */
  int bound_samples;            /* 2..1000, e.g. 20 */
  int continuous_acceleration;  /* 1: ask for it, fall back to p+v per axis where infeasible */
  dwm_qp_settings qp;
} dwm_transition_settings;
/* The transition's defaults, their one home: tracking_weight 1 (1/s^6), bound_samples 20,
 * continuous_acceleration 1 and qp {500 iterations, 1e-9}. The limits are the caller's: written
 * as 0, which dwm_transition_qp and dwm_transition_plan refuse, so none is taken by accident. */
DWM_API int dwm_transition_default_settings(dwm_transition_settings* out);
typedef struct dwm_transition_info {
  int status;                   /* DWM_QP_... of the first axis not solved (DWM_QP_SOLVED if all were) */
  int failed_axis;              /* -1 when every axis was solved */
  int acceleration_continuous;  /* 1 when every axis joins in acceleration too; 0 when some axis
                                   needed the p+v-only problem or continuity was not asked for */
  int iterations;
  double objective;
  double max_violation;
} dwm_transition_info;
/* The QP of one axis exactly as dwm_transition_plan poses it, for inspection and comparison:
 * n = 8, P (64), q (8), A_eq (m_eq * 8, m_eq = 6 with acceleration continuity else 4), b_eq,
 * A_in (3 * bound_samples * 8), l_in, u_in (3 * bound_samples). Buffers sized for m_eq = 6. */
DWM_API int dwm_transition_qp(const dwm_reference* committed, const dwm_reference* proposal, double t_h,
                              double duration_s, const dwm_transition_settings* settings, int axis,
                              double* P, double* q, size_t* m_eq, double* A_eq, double* b_eq,
                              double* A_in, double* l_in, double* u_in);
/* Solves the four axes and returns the transition segment on [t_h, t_h + duration_s]; `info` is
 * written in every case (status DWM_QP_NOT_RUN when the arguments are refused), `*out` only on
 * success (DWM_E_INFEASIBLE, DWM_E_NOT_CONVERGED or DWM_E_NOT_CONVEX when a QP fails). */
DWM_API int dwm_transition_plan(const dwm_reference* committed, const dwm_reference* proposal, double t_h,
                                double duration_s, const dwm_transition_settings* settings,
                                dwm_transition_info* info, dwm_reference** out);

/* ---- The setpoint frame (MAVLink 2) ---------------------------------------------------------- */

/* Longest frame written below: MAVLink 2 header (10) + SET_POSITION_TARGET_LOCAL_NED payload (53)
 * + checksum (2). */
#define DWM_MAVLINK_SETPOINT_FRAME_MAX 65

/* Sender and addressee of a frame, each 0..255 (otherwise DWM_E_INVALID_ARGUMENT); seq is the
 * sender's frame counter on the link. */
typedef struct dwm_mavlink_ids {
  int seq;
  int system_id;
  int component_id;
  int target_system;
  int target_component;
} dwm_mavlink_ids;

/* The unsigned MAVLink 2 frame of SET_POSITION_TARGET_LOCAL_NED (#84) for a sample laid out as
 * dwm_reference_evaluate writes it (DWM_SAMPLE_SIZE values): position, velocity, acceleration and
 * yaw are sent (each finite and within float32 range), yaw rate is sent as 0 and ignored
 * (type_mask 2048), MAV_FRAME_LOCAL_NED. frame_capacity >= DWM_MAVLINK_SETPOINT_FRAME_MAX;
 * *frame_length is the frame's length (trailing zero payload bytes dropped, as MAVLink 2 does). */
DWM_API int dwm_mavlink_setpoint_frame(const double* sample, uint32_t time_boot_ms, const dwm_mavlink_ids* ids,
                                       unsigned char* frame, size_t frame_capacity, size_t* frame_length);
/* The control tick's work in one call: dwm_reference_evaluate at t_s into sample, and that
 * sample's frame as dwm_mavlink_setpoint_frame (a sample that overflows is DWM_E_OVERFLOW, as
 * there). Nothing is written unless both succeed. */
DWM_API int dwm_reference_setpoint_frame(const dwm_reference* reference, double t_s, uint32_t time_boot_ms,
                                         const dwm_mavlink_ids* ids, double* sample, unsigned char* frame,
                                         size_t frame_capacity, size_t* frame_length);

#ifdef __cplusplus
}
#endif

#endif /* DIFFWAM_C_API_H */
