/* The compiled physics loop of robot/sim.py (Simulator.step_control with SimConfig(loop="c")).
 *
 * PyODE builds the world and reads its state; this library only runs the per-physics-step loop
 * on the same ODE objects, reached through the ids PyODE exposes (GeomObject._id(),
 * SpaceBase._id()): bodies from geoms (dGeomGetBody), the world from a body (dBodyGetWorld),
 * each hinge from the two bodies it joins (dConnectingJointList). Per physics step, exactly what
 * the Python loop does, in the same order and with the same floating-point operations:
 *   dSpaceCollide (the near callback: dCollide up to 150 points as PyODE's ode.collide(), cut
 *   at max_contacts, one contact joint each with the surface parameters, attached to the two
 *   bodies; the contact count; the floor-touch bit of the robot geom touching the floor)
 *   -> explicit PD on joints 0..n-1: tau = kp (target - q) - kd dq, clipped to +-tau_max, kept
 *   -> dWorldStep / dWorldQuickStep (timed) -> dJointGroupEmpty -> the touch mask logged
 *   -> the task's per-step reward added to *acc (tasks/crawl.py, tasks/turn.py).
 * Compile with -O2 -ffp-contract=off (no fused multiply-add: the Python side has none).
 */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <ode/ode.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define MAX_LINKS 62 /* category bits: one per link, then the floor and the walls */
#define MAX_JOINTS 64
#define COLLIDE_BUF 150 /* PyODE's ode.collide() asks dCollide for up to 150 points */

/* Per-step rewards (robot.cloop.REWARD_KINDS). */
enum { R_NONE = 0, R_CR2 = 1, R_CR = 2, R_TN2 = 3 };
/* Return codes of lsf_loop_run (robot.cloop). */
enum { OK = 0, NOT_FINITE = 1, JOINT_RATE = 2, BASE_SPEED = 3 };
/* Profile slots (this thread's CPU seconds): collide, PD, world step, empty + log, reward. */
enum { T_COLLIDE = 0, T_PD = 1, T_STEP = 2, T_EMPTY = 3, T_REWARD = 4 };

typedef struct {
    dWorldID world;
    dSpaceID space;
    dJointGroupID group; /* our contact group (PyODE's JointGroup has no id accessor) */
    dGeomID floor;
    int n_links, n_joints, base, quick, max_contacts, hypot_311;
    dGeomID geoms[MAX_LINKS];
    dBodyID bodies[MAX_LINKS];
    dJointID joints[MAX_JOINTS];
    dContact surface; /* template: everything but .geom */
    double kp, kd, tau_max, dt, max_joint_rate, max_base_speed;
    long contacts;    /* contact points since the reset */
    uint64_t mask;    /* this step's floor-touch bits */
} Loop;

static double now_s(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t); /* time.perf_counter's clock */
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static double cpu_s(void) {
    struct timespec t;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t); /* time.thread_time's clock */
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

/* ------------------------------------------------------------------ math.hypot of CPython
 * CPython's math.hypot(x, y) is its own vector_norm(), not libm's hypot (they differ in the last
 * bit for some inputs). Two versions: CPython 3.10-3.11 (Veltkamp split, three compensation
 * sums) and 3.12+ (fma products); robot.cloop picks the one of the running interpreter. */
static const double T27 = 134217729.0; /* 2**27 + 1 */

static double norm_311(double *vec, int n, double max) {
    double x, scale, oldcsum, csum = 1.0, frac1 = 0.0, frac2 = 0.0, frac3 = 0.0;
    double t, hi, lo, h;
    int max_e, i;
    frexp(max, &max_e);
    if (max_e >= -1023) {
        scale = ldexp(1.0, -max_e);
        for (i = 0; i < n; i++) {
            x = vec[i];
            x *= scale;
            t = x * T27;
            hi = t - (t - x);
            lo = x - hi;
            x = hi * hi;
            oldcsum = csum;
            csum += x;
            frac1 += (oldcsum - csum) + x;
            x = 2.0 * hi * lo;
            oldcsum = csum;
            csum += x;
            frac2 += (oldcsum - csum) + x;
            frac3 += lo * lo;
        }
        h = sqrt(csum - 1.0 + (frac1 + frac2 + frac3));
        x = h;
        t = x * T27;
        hi = t - (t - x);
        lo = x - hi;
        x = -hi * hi;
        oldcsum = csum;
        csum += x;
        frac1 += (oldcsum - csum) + x;
        x = -2.0 * hi * lo;
        oldcsum = csum;
        csum += x;
        frac2 += (oldcsum - csum) + x;
        x = -lo * lo;
        oldcsum = csum;
        csum += x;
        frac3 += (oldcsum - csum) + x;
        x = csum - 1.0 + (frac1 + frac2 + frac3);
        return (h + x / (2.0 * h)) / scale;
    }
    for (i = 0; i < n; i++) { /* max_e < -1023: divide by max instead of scaling */
        x = vec[i];
        x /= max;
        x = x * x;
        oldcsum = csum;
        csum += x;
        frac1 += (oldcsum - csum) + x;
    }
    return max * sqrt(csum - 1.0 + frac1);
}

static double norm_312(double *vec, int n, double max) {
    double x, h, scale, csum = 1.0, frac1 = 0.0, frac2 = 0.0, p, pl, s, sl;
    int max_e, i;
    frexp(max, &max_e);
    if (max_e < -1023) {
        for (i = 0; i < n; i++) vec[i] /= 2.2250738585072014e-308; /* DBL_MIN */
        return 2.2250738585072014e-308 * norm_312(vec, n, max / 2.2250738585072014e-308);
    }
    scale = ldexp(1.0, -max_e);
    for (i = 0; i < n; i++) {
        x = vec[i] * scale;
        p = x * x;
        pl = fma(x, x, -p);
        s = csum + p;
        sl = (csum - s) + p;
        csum = s;
        frac1 += pl;
        frac2 += sl;
    }
    h = sqrt(csum - 1.0 + (frac1 + frac2));
    p = -h * h;
    pl = fma(-h, h, -p);
    s = csum + p;
    sl = (csum - s) + p;
    csum = s;
    frac1 += pl;
    frac2 += sl;
    x = csum - 1.0 + (frac1 + frac2);
    h += x / (2.0 * h);
    return h / scale;
}

/* math.hypot(x, y); hypot_311 selects the CPython version. */
double lsf_py_hypot(double x, double y, int hypot_311) {
    double vec[2] = {fabs(x), fabs(y)}, max = 0.0;
    int found_nan = isnan(vec[0]) || isnan(vec[1]);
    if (vec[0] > max) max = vec[0];
    if (vec[1] > max) max = vec[1];
    if (isinf(max)) return max;
    if (found_nan) return NAN;
    if (max == 0.0) return max;
    return hypot_311 ? norm_311(vec, 2, max) : norm_312(vec, 2, max);
}

/* ------------------------------------------------------------------ the loop */
static void near_callback(void *data, dGeomID g1, dGeomID g2) {
    Loop *s = data;
    dContactGeom cg[COLLIDE_BUF];
    int n = dCollide(g1, g2, COLLIDE_BUF, cg, sizeof(dContactGeom));
    if (n == 0) return;
    if (n > s->max_contacts) n = s->max_contacts;
    dBodyID b1 = dGeomGetBody(g1), b2 = dGeomGetBody(g2);
    for (int i = 0; i < n; i++) {
        dContact c = s->surface;
        c.geom = cg[i];
        dJointAttach(dJointCreateContact(s->world, s->group, &c), b1, b2);
    }
    s->contacts += n;
    dGeomID other = g1 == s->floor ? g2 : (g2 == s->floor ? g1 : 0);
    if (other)
        for (int k = 0; k < s->n_links; k++)
            if (s->geoms[k] == other) {
                s->mask |= (uint64_t)1 << k;
                break;
            }
}

/* The hinge joining bodies a and b (contacts are never present when this is called). */
static dJointID hinge_between(dBodyID a, dBodyID b) {
    dJointID list[MAX_JOINTS];
    int n = dConnectingJointList(a, b, list);
    for (int i = 0; i < n && i < MAX_JOINTS; i++)
        if (dJointGetType(list[i]) == dJointTypeHinge) return list[i];
    return 0;
}

/* A loop on PyODE's world. geoms: the links' geom ids in model order; parents/children: the
 * link indices each hinge joins, in joint order; params: kp, kd, tau_max, dt, mu (negative:
 * infinity), bounce, bounce_vel, soft_cfm, max_joint_rate, max_base_speed; ints: base link,
 * quick (0/1), max_contacts, hypot_311. NULL if an object is missing. */
Loop *lsf_loop_new(void *space, void *floor, void *const *geoms, int n_links, const int *parents,
                   const int *children, int n_joints, const double *params, const int *ints) {
    if (n_links < 1 || n_links > MAX_LINKS || n_joints < 0 || n_joints > MAX_JOINTS) return NULL;
    Loop *s = calloc(1, sizeof(Loop));
    if (!s) return NULL;
    s->space = (dSpaceID)space;
    s->floor = (dGeomID)floor;
    s->n_links = n_links;
    s->n_joints = n_joints;
    for (int k = 0; k < n_links; k++) {
        s->geoms[k] = (dGeomID)geoms[k];
        s->bodies[k] = dGeomGetBody(s->geoms[k]);
        if (!s->bodies[k]) {
            free(s);
            return NULL;
        }
    }
    s->world = dBodyGetWorld(s->bodies[0]);
    for (int i = 0; i < n_joints; i++) {
        if (parents[i] < 0 || parents[i] >= n_links || children[i] < 0 || children[i] >= n_links)
            goto fail;
        s->joints[i] = hinge_between(s->bodies[parents[i]], s->bodies[children[i]]);
        if (!s->joints[i]) goto fail;
    }
    s->kp = params[0], s->kd = params[1], s->tau_max = params[2], s->dt = params[3];
    memset(&s->surface, 0, sizeof s->surface); /* PyODE's Contact(): zeroed, then set */
    s->surface.surface.mode = dContactBounce | dContactSoftCFM;
    s->surface.surface.mu = params[4] < 0 ? dInfinity : params[4];
    s->surface.surface.bounce = params[5];
    s->surface.surface.bounce_vel = params[6];
    s->surface.surface.soft_cfm = params[7];
    s->max_joint_rate = params[8], s->max_base_speed = params[9];
    s->base = ints[0], s->quick = ints[1], s->max_contacts = ints[2], s->hypot_311 = ints[3];
    if (s->base < 0 || s->base >= n_links) goto fail;
    s->group = dJointGroupCreate(0);
    return s;
fail:
    free(s);
    return NULL;
}

void lsf_loop_free(Loop *s) {
    if (!s) return;
    if (s->group) dJointGroupDestroy(s->group); /* empty: touches no body or world */
    free(s);
}

long lsf_loop_contacts(const Loop *s) { return s->contacts; }

/* The joint angles as PyODE's HingeJoint.getAngle() reads them (a test of the binding). */
void lsf_loop_angles(const Loop *s, double *out) {
    for (int i = 0; i < s->n_joints; i++) out[i] = dJointGetHingeAngle(s->joints[i]);
}

static double step_reward(const Loop *s, int kind, double k) {
    dBodyID b = s->bodies[s->base];
    const dReal *v = dBodyGetLinearVel(b);
    if (kind == R_CR2) {
        /* tasks/crawl.py cr2: 0.01 * (v[0] * r[2] + v[1] * r[5]) - 0.001 * abs(w[2]), where
         * PyODE's getRotation() r = (R[0], R[1], R[2], R[4], R[5], R[6], R[8], R[9], R[10]) */
        const dReal *r = dBodyGetRotation(b), *w = dBodyGetAngularVel(b);
        return 0.01 * (v[0] * r[2] + v[1] * r[6]) - 0.001 * fabs(w[2]);
    }
    if (kind == R_CR) return 0.01 * v[0] - 0.1 * v[1] * v[1]; /* tasks/crawl.py cr */
    /* tasks/turn.py tn2: k * w[2] - 0.0001 * math.hypot(v[0], v[1]) */
    const dReal *w = dBodyGetAngularVel(b);
    return k * w[2] - 0.0001 * lsf_py_hypot(v[0], v[1], s->hypot_311);
}

/* n_steps physics steps holding target[0..n_joints-1]. taus: the last PD torques (out);
 * touch_log: one floor-touch mask per step (out, n_steps); *acc: the reward sum (in/out, kind
 * R_NONE: untouched); *ode_s: wall seconds inside the world step (added); timers: NULL or 5
 * profile slots of thread CPU seconds (added; robust on a shared host), all of them if
 * all_phases, else only the world step's (two clock reads per step); diverged: (worst joint
 * rate, base speed) when not OK. */
int lsf_loop_run(Loop *s, const double *target, int n_steps, int reward_kind, double reward_k,
                 double *acc, double *taus, int64_t *touch_log, double *ode_s, double *timers,
                 int all_phases, double *diverged) {
    double *all = all_phases ? timers : NULL;
    const double kp = s->kp, kd = s->kd, tau_max = s->tau_max, dt = s->dt;
    double ode = 0.0, a = *acc, t0, t1, c0 = 0.0, c1;
    for (int step = 0; step < n_steps; step++) {
        s->mask = 0;
        if (all) c0 = cpu_s();
        dSpaceCollide(s->space, s, near_callback);
        if (all) {
            c1 = cpu_s();
            timers[T_COLLIDE] += c1 - c0;
            c0 = c1;
        }
        for (int i = 0; i < s->n_joints; i++) {
            dJointID h = s->joints[i];
            double tau = kp * (target[i] - dJointGetHingeAngle(h)) - kd * dJointGetHingeAngleRate(h);
            if (tau > tau_max)
                tau = tau_max;
            else if (tau < -tau_max)
                tau = -tau_max;
            dJointAddHingeTorque(h, tau);
            taus[i] = tau;
        }
        if (all) {
            c1 = cpu_s();
            timers[T_PD] += c1 - c0;
            c0 = c1;
        } else if (timers)
            c0 = cpu_s();
        t0 = now_s();
        if (s->quick)
            dWorldQuickStep(s->world, dt);
        else
            dWorldStep(s->world, dt);
        t1 = now_s();
        ode += t1 - t0;
        if (timers) {
            c1 = cpu_s();
            timers[T_STEP] += c1 - c0;
            c0 = c1;
        }
        dJointGroupEmpty(s->group);
        touch_log[step] = (int64_t)s->mask;
        if (all) {
            c1 = cpu_s();
            timers[T_EMPTY] += c1 - c0;
            c0 = c1;
        }
        if (reward_kind != R_NONE) a += step_reward(s, reward_kind, reward_k);
        if (all) timers[T_REWARD] += cpu_s() - c0;
    }
    *acc = a;
    *ode_s += ode;
    /* Simulator._check_divergence */
    dBodyID b = s->bodies[s->base];
    const dReal *v = dBodyGetLinearVel(b), *p = dBodyGetPosition(b);
    double worst = 0.0;
    int finite = 1;
    for (int i = 0; i < s->n_joints; i++) {
        double r = dJointGetHingeAngleRate(s->joints[i]);
        if (!isfinite(r)) finite = 0;
        if (fabs(r) > worst) worst = fabs(r);
    }
    for (int i = 0; i < 3; i++)
        if (!isfinite(v[i]) || !isfinite(p[i])) finite = 0;
    if (!finite) return NOT_FINITE;
    double speed = sqrt(((0.0 + v[0] * v[0]) + v[1] * v[1]) + v[2] * v[2]);
    diverged[0] = worst, diverged[1] = speed;
    if (worst > s->max_joint_rate) return JOINT_RATE;
    if (speed > s->max_base_speed) return BASE_SPEED;
    return OK;
}

/* lsf_loop_run on each of the n_rows rows of targets (n_rows x n_joints, row-major) in turn,
 * n_steps physics steps each: one DCOB action's control steps (Simulator.step_controls), the
 * same steps and checks as n_rows calls. Stops after the first row whose divergence check is
 * not OK and returns its code; *rows_done: the rows run (that one included); touch_log:
 * rows_done * n_steps masks; *acc and *ode_s carried from row to row. */
int lsf_loop_run_rows(Loop *s, const double *targets, int n_rows, int n_steps, int reward_kind,
                      double reward_k, double *acc, double *taus, int64_t *touch_log,
                      double *ode_s, double *timers, int all_phases, double *diverged,
                      int *rows_done) {
    int code = OK, row = 0;
    while (row < n_rows && code == OK) {
        code = lsf_loop_run(s, targets + (long)row * s->n_joints, n_steps, reward_kind, reward_k,
                            acc, taus, touch_log + (long)row * n_steps, ode_s, timers,
                            all_phases, diverged);
        row++;
    }
    *rows_done = row;
    return code;
}

/* Simulator.update_contact_filter's low-pass: scipy.signal.lfilter(b, a, flags, axis=0, zi=zi)
 * on the per-link floor-touch bits of n masks, with scipy's direct form II transposed in its
 * operation order (b and a already divided by a[0], as scipy does first). zi: 2 x n_links
 * (row-major), updated; level: each link's last output; touched: set to 1 where an output
 * exceeded threshold. */
void lsf_contact_filter(const double *b, const double *a, const int64_t *masks, long n,
                        int n_links, double *zi, double threshold, double *level,
                        uint8_t *touched) {
    for (int k = 0; k < n_links; k++) {
        double z0 = zi[k], z1 = zi[n_links + k], y = 0.0;
        int hit = 0;
        for (long t = 0; t < n; t++) {
            double x = (double)((masks[t] >> k) & 1);
            y = z0 + b[0] * x;
            z0 = z1 + x * b[1] - y * a[1];
            z1 = x * b[2] - y * a[2];
            if (y > threshold) hit = 1;
        }
        zi[k] = z0, zi[n_links + k] = z1;
        if (n > 0) level[k] = y;
        if (hit) touched[k] = 1;
    }
}
