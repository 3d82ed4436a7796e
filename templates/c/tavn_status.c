#include "tavn_status.h"

const char *tavn_status_string(int status)
{
    switch (status) {
    case TAVN_OK: return "success";
    case TAVN_QP_MAX_ITER: return "QP iteration limit reached (projected iterate used)";
    case TAVN_QP_SINGULAR: return "QP reduced Hessian not positive definite";
    case TAVN_QP_TERMINAL_SINGULAR: return "QP terminal constraint not reachable with the free controls";
    case TAVN_NONFINITE_RESULT: return "non-finite value in the solution";
    case TAVN_MODEL_ERROR: return "model function evaluation failed";
    case TAVN_PLANNER_TARGET_LOST: return "planner: the solution loses the target (behind the camera at a node)";
    case TAVN_PLANNER_LINESEARCH: return "planner: line search failed (no decrease of the merit function)";
    case TAVN_PLANNER_MAX_ITER_REACHED: return "planner: SQP iteration limit reached (PBVS fallback stored)";
    case TAVN_PLANNER_CUT_SHORT: return "planner: cut short by its budget (best feasible iterate stored)";
    case TAVN_PLANNER_STATE_VIOLATION: return "planner: converged, but a soft state constraint is violated beyond its tolerance (solution stored)";
    case TAVN_TRACKER_STATE_VIOLATION: return "tracker: the plan violates a soft state constraint beyond its tolerance (its first input applied)";
    case TAVN_PLANNER_CUT_SHORT_FALLBACK: return "planner: cut short by its budget before a feasible iterate (PBVS fallback stored)";
    case TAVN_ERR_NULL: return "NULL pointer argument";
    case TAVN_ERR_RANGE: return "stage index out of range";
    case TAVN_ERR_NONFINITE_INPUT: return "non-finite (NaN or Inf) input";
    case TAVN_ERR_NOT_INITIALIZED: return "solver struct not initialised";
    case TAVN_ERR_ARGUMENT: return "invalid argument";
    case TAVN_ERR_TARGET_BEHIND: return "target behind the camera at the start or the goal";
    case TAVN_ERR_INPUT_RANGE: return "input out of range (magnitude above TAVN_INPUT_MAX)";
    case TAVN_ERR_CORRUPT: return "solver struct corrupted (an internal count or index out of range)";
    case TAVN_OBS_NUMERIC: return "observer: update would give a non-finite state; state unchanged";
    case TAVN_OBS_ERR_NULL: return "observer: NULL pointer argument";
    case TAVN_OBS_ERR_NONFINITE: return "observer: non-finite input (NaN or Inf); state unchanged";
    case TAVN_OBS_ERR_PARAMS: return "observer: params out of range (dt, g, r_*, init_std_*, f_max > 0; drag_kd, q_* >= 0)";
    case TAVN_OBS_ERR_NOT_INITIALIZED: return "observer: not initialised (call init, then reset)";
    case TAVN_OBS_ERR_INPUT_RANGE: return "observer: input out of range (magnitude above TAVN_INPUT_MAX); state unchanged";
    case TAVN_OBS_ERR_CORRUPT: return "observer: struct corrupted (stored parameters or state invalid)";
    default: return "unknown status";
    }
}
