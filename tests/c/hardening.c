/* C regression driver for the hardening holes (issue 13) and one short closed loop.
 * Built against a generated folder, normally (tests/test_c_hardening.py) and with
 * -fsanitize=address,undefined (make sanitize).  Exit 0 when every check holds. */
#include <float.h>

#include "tavn_observer.h"
#include "tavn_observer_params.h"
#include "tavn_check.h"
#include "tavn_util.h"

static const double X0[TAVN_NX] = {8.0, -12.0, 14.0, 0.0, 0.0, 1.918, 0.0, 0.0, 0.0};
static const double XG[TAVN_NX] = {6.0, 2.0, 9.4, 0.0, 0.0, 1.57, 0.0, 0.0, 0.0};
static const double TARGET[3] = {5.948112675780602, 5.908813041766038, 7.971919426697325};

static tavn_planner pl;    /* large: static storage, as on a microcontroller */
static tavn_tracker tr;

static void tiny_and_long_tf(void)
{
    static const double tfs[] = {1e-308, 1e-160, 1e-30, 1e-3, 0.00999, 50.0001, 1e3, -1.0,
                                 0.0};
    double x[TAVN_NX];
    size_t i;
    for (i = 0; i < sizeof tfs / sizeof tfs[0]; ++i) {
        int s;
        CHECK(tavn_planner_init(&pl) == TAVN_OK, "init");
        s = tavn_planner_cold_start(&pl, X0, XG, tfs[i]);
        CHECK(s == TAVN_ERR_ARGUMENT, "cold_start t_f %g: status %d", tfs[i], s);
        s = tavn_planner_solve(&pl, X0, XG, TARGET, tfs[i]);
        CHECK(s == TAVN_ERR_ARGUMENT, "solve t_f %g: status %d", tfs[i], s);
        CHECK(check_planner_plan(&pl), "solve t_f %g: stored fallback not finite", tfs[i]);
        CHECK(tavn_planner_get_solution(&pl, 0, x, NULL) == 0 && x[0] == X0[0], "fallback x0");
    }
    /* the ends of the accepted range give finite plans */
    CHECK(tavn_planner_cold_start(&pl, X0, XG, TAVN_PLANNER_TF_MIN) == TAVN_OK, "cold t_f min");
    CHECK(check_planner_plan(&pl), "cold start at t_f min not finite");
    CHECK(tavn_planner_cold_start(&pl, X0, XG, TAVN_PLANNER_TF_MAX) == TAVN_OK, "cold t_f max");
    CHECK(check_planner_plan(&pl), "cold start at t_f max not finite");
}

static void long_tf_solved(void)
{
    /* the upper end of the range is solved on the paper's problem */
    int s;
    tavn_planner_init(&pl);
    s = tavn_planner_solve(&pl, X0, XG, TARGET, TAVN_PLANNER_TF_MAX);
    CHECK(s == TAVN_OK, "solve at t_f max %g: status %d (%s)", TAVN_PLANNER_TF_MAX, s,
          tavn_status_string(s));
    CHECK(check_planner_plan(&pl), "plan at t_f max not finite");
}

static void clamp_nan(void)
{
    /* a NaN never passes through the clamp every stored command goes through */
    double v = tavn_clampd(NAN, -1.0, 2.0), w = tavn_clampd(-NAN, -1.0, 2.0);
    CHECK(v >= -1.0 && v <= 2.0 && w >= -1.0 && w <= 2.0, "clamp(NaN) = %g, %g", v, w);
    CHECK(tavn_clampd(3.0, -1.0, 2.0) == 2.0 && tavn_clampd(-3.0, -1.0, 2.0) == -1.0
          && tavn_clampd(0.5, -1.0, 2.0) == 0.5 && tavn_clampd(INFINITY, -1.0, 2.0) == 2.0,
          "clamp of numbers");
}

static void null_target(void)
{
    double x1[TAVN_NX], x[TAVN_NX];
    int s, i, it;
    double kkt, obj, dfc;
    int qpi;
    tavn_planner_init(&pl);
    s = tavn_planner_solve(&pl, X0, XG, TARGET, 6.6);
    CHECK(s == TAVN_OK, "paper solve: %d", s);
    for (i = 0; i < TAVN_NX; ++i) x1[i] = X0[i] + (i < 3 ? 1.0 : 0.0);
    s = tavn_planner_solve(&pl, x1, XG, NULL, 6.6);
    CHECK(s == TAVN_ERR_NULL, "NULL target: %d", s);
    tavn_planner_get_solution(&pl, 0, x, NULL);
    CHECK(x[0] == x1[0] && x[1] == x1[1] && x[2] == x1[2], "NULL target kept the old x0");
    CHECK(pl.warm == 0 && pl.lam_warm == 0, "NULL target kept the warm flags");
    CHECK(check_planner_plan(&pl), "NULL target fallback not finite");
    tavn_planner_get_solution(&pl, TAVN_PLANNER_N, x, NULL);
    CHECK(x[0] == XG[0] && x[2] == XG[2], "fallback ends at the goal");
    /* NULL x0: no fallback possible, but the warm start is dropped */
    s = tavn_planner_solve(&pl, X0, XG, TARGET, 6.6);
    CHECK(s == TAVN_OK && pl.warm, "re-solve");
    CHECK(tavn_planner_solve(&pl, NULL, XG, TARGET, 6.6) == TAVN_ERR_NULL, "NULL x0");
    CHECK(pl.warm == 0 && pl.lam_warm == 0, "NULL x0 kept the warm flags");
    tavn_planner_stats(&pl, &it, &kkt, &obj, &dfc, &qpi);
}

static void set_guess_consistent(void)
{
    double u_hi[TAVN_NU] = {0.0, 0.0, 0.0, 0.0}, x[TAVN_NX], u[TAVN_NU];
    int i, sp, st;
    for (i = 0; i < TAVN_NU; ++i) u_hi[i] = tavn_tracker_u_max[i];
    u_hi[1] = tavn_tracker_u_max[1] + 0.1;          /* outside the box */
    tavn_planner_init(&pl);
    tavn_tracker_init(&tr);
    sp = tavn_planner_set_guess(&pl, 3, NULL, u_hi);
    st = tavn_tracker_set_guess(&tr, 3, NULL, u_hi);
    CHECK(sp == TAVN_ERR_INPUT_RANGE && st == TAVN_ERR_INPUT_RANGE,
          "out-of-box u: planner %d, tracker %d", sp, st);
    tavn_planner_get_solution(&pl, 3, x, u);
    CHECK(u[1] <= tavn_tracker_u_max[1], "refused guess was stored");
    u_hi[1] = tavn_tracker_u_max[1];                 /* on the bound: accepted by both */
    CHECK(tavn_planner_set_guess(&pl, 3, NULL, u_hi) == 0, "planner: u on the bound");
    CHECK(tavn_tracker_set_guess(&tr, 3, NULL, u_hi) == 0, "tracker: u on the bound");
}

static void observer_codes(void)
{
    static tavn_observer obs;
    double y[TAVN_OBSERVER_NY] = {1, 2, 3, 0, 0, 0, 0, 0, 0}, f[3];
    double u[TAVN_OBSERVER_NU] = {0, 0, 0, 9.81};
    int codes[] = {TAVN_OBSERVER_ERR_NULL, TAVN_OBSERVER_ERR_NONFINITE, TAVN_OBSERVER_ERR_PARAMS,
                   TAVN_OBSERVER_ERR_NOT_INITIALISED, TAVN_OBSERVER_ERR_NUMERIC,
                   TAVN_OBSERVER_ERR_INPUT_RANGE, TAVN_OBSERVER_ERR_CORRUPT};
    size_t i;
    int s;
    /* its own range: no code is one of the tracker's/planner's (-20 .. 20) */
    for (i = 0; i < sizeof codes / sizeof codes[0]; ++i) {
        CHECK(codes[i] > 100 || codes[i] < -100, "observer code %d in the library range", codes[i]);
        CHECK(check_known_status(codes[i]), "observer code %d unknown to tavn_status_string",
              codes[i]);
        CHECK(strstr(tavn_status_string(codes[i]), "observer") != NULL, "string of %d",
              codes[i]);
    }
    /* garbage bytes are refused */
    memset(&obs, 0xA5, sizeof obs);
    s = tavn_observer_force(&obs, f);
    CHECK(s == TAVN_OBSERVER_ERR_NOT_INITIALISED, "garbage struct: force status %d", s);
    CHECK(tavn_observer_update(&obs, y) == TAVN_OBSERVER_ERR_NOT_INITIALISED, "garbage update");
    CHECK(tavn_observer_init(&obs, &tavn_observer_default_params) == 0, "init");
    CHECK(tavn_observer_reset(&obs, y) == 0, "reset");
    /* the input magnitude limit */
    y[0] = 2e6;
    CHECK(tavn_observer_update(&obs, y) == TAVN_OBSERVER_ERR_INPUT_RANGE, "|p| 2e6");
    CHECK(tavn_observer_reset(&obs, y) == TAVN_OBSERVER_ERR_INPUT_RANGE, "reset |p| 2e6");
    y[0] = 1.0;
    u[3] = -1e7;
    CHECK(tavn_observer_predict(&obs, u) == TAVN_OBSERVER_ERR_INPUT_RANGE, "|u| 1e7");
    u[3] = 9.81;
    CHECK(tavn_observer_update(&obs, y) == 0 && tavn_observer_predict(&obs, u) == 0, "ok");
    /* corrupted fields behind an intact magic */
    obs.params.dt = -1.0;
    CHECK(tavn_observer_force(&obs, f) == TAVN_OBSERVER_ERR_CORRUPT, "corrupt dt");
    obs.params = tavn_observer_default_params;
    obs.z[7] = NAN;
    CHECK(tavn_observer_force(&obs, f) == TAVN_OBSERVER_ERR_CORRUPT, "corrupt z");
    obs.z[7] = 0.0;
    obs.initialised = 77;
    CHECK(tavn_observer_update(&obs, y) == TAVN_OBSERVER_ERR_CORRUPT, "corrupt initialised");
    obs.initialised = 2;
    CHECK(tavn_observer_force(&obs, f) == 0 && check_finite_vec(f, 3), "restored");
}

static void corrupted_structs(void)
{
    double x[TAVN_NX], u[TAVN_NU];
    int s;
    /* planner: counts and indices behind an intact magic */
    tavn_planner_init(&pl);
    pl.qp.N = 0x7fffffff;
    s = tavn_planner_solve(&pl, X0, XG, TARGET, 6.6);
    CHECK(s == TAVN_ERR_CORRUPT, "planner qp.N: %d", s);
    tavn_planner_init(&pl);
    pl.st[7].act[2] = 0x7fffffff;
    CHECK(tavn_planner_solve(&pl, X0, XG, TARGET, 6.6) == TAVN_ERR_CORRUPT, "planner act");
    tavn_planner_init(&pl);
    pl.qp.a_row[0] = 200;     /* column 0 has a structural non-zero: row 0 is read */
    CHECK(tavn_planner_solve(&pl, X0, XG, TARGET, 6.6) == TAVN_ERR_CORRUPT, "planner a_row");
    tavn_planner_init(&pl);
    pl.qp.piv[3] = -4;
    CHECK(tavn_planner_get_solution(&pl, 0, x, u) == TAVN_ERR_CORRUPT, "planner piv");
    tavn_planner_init(&pl);
    pl.qp.max_iter = -3;
    CHECK(tavn_planner_reset(&pl) == TAVN_ERR_CORRUPT, "planner max_iter");
    tavn_planner_init(&pl);
    pl.qp.nonconvex = 3;
    CHECK(tavn_planner_solve(&pl, X0, XG, TARGET, 6.6) == TAVN_ERR_CORRUPT, "planner nonconvex");
    /* tracker */
    tavn_tracker_init(&tr);
    tr.qp.N = -5;
    s = tavn_tracker_step(&tr, X0, u);
    CHECK(s == TAVN_ERR_CORRUPT, "tracker qp.N: %d", s);
    tavn_tracker_init(&tr);
    tr.st[2].act[0] = -0x7fffffff;
    CHECK(tavn_tracker_step(&tr, X0, u) == TAVN_ERR_CORRUPT, "tracker act");
    tavn_tracker_init(&tr);
    tr.qp.b_nz[1] = 250;
    CHECK(tavn_tracker_preparation(&tr) == TAVN_ERR_CORRUPT, "tracker b_nz");
    tavn_tracker_init(&tr);
    tr.qp.nhist = -1;
    CHECK(tavn_tracker_shift(&tr) == TAVN_ERR_CORRUPT, "tracker nhist");
}

/* One short closed loop: plan the paper's manoeuvre, then track it for 300 ticks on the
 * tracker's own prediction (x <- x_1 of its plan), the observer filtering the state. */
static void closed_loop(void)
{
    static tavn_observer obs;
    double x[TAVN_NX], u[TAVN_NU], xr[TAVN_NX], ur[TAVN_NU], f[3];
    int s, k, j, i, ticks = 300;
    s = tavn_planner_init(&pl);
    s = s ? s : tavn_planner_solve(&pl, X0, XG, TARGET, 6.6);
    CHECK(s == TAVN_OK, "plan: %d", s);
    CHECK(tavn_tracker_init(&tr) == 0, "tracker init");
    CHECK(tavn_observer_init(&obs, &tavn_observer_default_params) == 0, "observer init");
    for (i = 0; i < TAVN_NX; ++i) x[i] = X0[i];
    CHECK(tavn_observer_reset(&obs, x) == 0, "observer reset");
    for (k = 0; k < ticks; ++k) {
        double t = k * TAVN_TRACKER_DT;
        for (j = 0; j <= TAVN_TRACKER_N; ++j) {
            double tj = t + j * TAVN_TRACKER_DT, hk = 6.6 / TAVN_PLANNER_N;
            int n = (int)(tj / hk);
            if (n > TAVN_PLANNER_N) n = TAVN_PLANNER_N;
            tavn_planner_get_solution(&pl, n, xr, n < TAVN_PLANNER_N ? ur : NULL);
            if (n >= TAVN_PLANNER_N) {
                ur[0] = ur[1] = ur[2] = 0.0;
                ur[3] = 9.81;
            }
            s = tavn_tracker_set_reference(&tr, j, xr, j < TAVN_TRACKER_N ? ur : NULL);
            CHECK(s == TAVN_OK, "set_reference %d: %d", j, s);
        }
        CHECK(tavn_observer_force(&obs, f) == 0, "force");
        CHECK(tavn_tracker_set_disturbance(&tr, f) == 0, "disturbance");
        s = tavn_tracker_step(&tr, x, u);
        CHECK(check_known_status(s) && s >= 0, "step %d: status %d", k, s);
        CHECK(check_command_ok(u), "step %d: command out of bounds", k);
        CHECK(check_tracker_plan(&tr), "step %d: tracker plan not finite", k);
        tavn_tracker_get_solution(&tr, 1, x, NULL);
        CHECK(tavn_observer_predict(&obs, u) == 0, "predict");
        CHECK(tavn_observer_update(&obs, x) == 0, "update");
        tavn_tracker_shift(&tr);
    }
    for (i = 0; i < 3; ++i)
        CHECK(fabs(x[i] - XG[i]) < 0.05, "closed loop did not reach the goal: axis %d, %g", i,
              x[i] - XG[i]);
}

static const struct {
    const char *name;
    void (*run)(void);
} CHECKS[] = {{"tiny_and_long_tf", tiny_and_long_tf}, {"long_tf_solved", long_tf_solved},
              {"clamp_nan", clamp_nan},               {"null_target", null_target},
              {"set_guess_consistent", set_guess_consistent},
              {"observer_codes", observer_codes},     {"corrupted_structs", corrupted_structs},
              {"closed_loop", closed_loop}};

/* hardening [NAME]: every check, or only the one named */
int main(int argc, char **argv)
{
    size_t i, ran = 0;
    for (i = 0; i < sizeof CHECKS / sizeof CHECKS[0]; ++i)
        if (argc < 2 || strcmp(argv[1], CHECKS[i].name) == 0) {
            CHECKS[i].run();
            printf("hardening: %s passed\n", CHECKS[i].name);
            ++ran;
        }
    if (!ran) {
        fprintf(stderr, "hardening: no check named %s\n", argv[1]);
        return 2;
    }
    return 0;
}
