/* Pure-C driver of the lsf humanoid: the physical-limit anchor of `lsf bench sim`.
 *
 * It builds exactly the world of robot/sim.py (Simulator._build + reset) from the model text of
 * robot.model.export_text(), imposes a pose whose per-link world positions and quaternions the
 * Python side computed (forward_kinematics), then replays per-control-step PD targets with the
 * same per-physics-step order as Simulator.step_control:
 *     collide -> PD on joints 0..16 -> dWorldStep / dWorldQuickStep -> empty the contact group.
 * Only the stepping loop after the warm-up control steps is timed: wall clock (CLOCK_MONOTONIC)
 * and this thread's CPU time (CLOCK_THREAD_CPUTIME_ID, robust to a loaded host).
 *
 * Usage: sim_c MODEL_TXT POSES_TXT TARGETS_BIN POSE step|quick QUICK_ITERS WARMUP SUBSTEPS
 *   MODEL_TXT   robot.model.export_text()
 *   POSES_TXT   "pose NAME N" then N lines "px py pz qw qx qy qz", per pose
 *   TARGETS_BIN float64, n_control x n_joints, native byte order
 *   WARMUP      control steps run before the timed loop
 *   SUBSTEPS    physics steps per control step (25)
 * Prints one JSON object: us_per_step, cpu_us_per_step, contacts_per_step, steps, contacts, final body states
 * (pos, quat, linear vel, angular vel; %.17g so that the Python side can compare bit for bit).
 *
 * Not part of the package. Build: gcc -O2 -ffp-contract=off sim_c.c -o sim_c -lode -lm
 */
#define _POSIX_C_SOURCE 199309L /* clock_gettime under -std=c11 */
#include <math.h>
#include <ode/ode.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define MAX_LINKS 32
#define MAX_JOINTS 32
#define COLLIDE_BUF 150 /* PyODE's ode.collide() asks dCollide for up to 150 points */

/* ODE 0.16 hinge parameter numbers (robot/sim.py PARAM_*). */
#define P_LO_STOP 0
#define P_HI_STOP 1
#define P_FUDGE 6

typedef struct {
    int shape; /* 0 box, 1 sphere, 2 capsule */
    double size[3], mass, pos[3], quat[4];
    int mass_axis;
} Link;

typedef struct {
    int parent, child, limited;
    double axis[3], anchor[3], lo, hi;
} Joint;

typedef struct {
    double gravity[3], erp, cfm, fudge, dt;
    double mu, bounce, bounce_vel, soft_cfm;
    int max_contacts;
    double kp, kd, tau_max, base_height;
    int n_links, n_joints;
    Link links[MAX_LINKS];
    Joint joints[MAX_JOINTS];
} Model;

typedef struct {
    dWorldID world;
    dSpaceID space;
    dJointGroupID group;
    dBodyID bodies[MAX_LINKS];
    dGeomID geoms[MAX_LINKS];
    dJointID joints[MAX_JOINTS];
    dGeomID floor;
    dContact surface; /* template: everything but .geom */
    int max_contacts;
    long contacts;
} Sim;

static void die(const char *what, const char *detail) {
    fprintf(stderr, "sim_c: %s%s%s\n", what, detail ? ": " : "", detail ? detail : "");
    exit(2);
}

static void expect(FILE *f, const char *word) {
    char buf[64];
    if (fscanf(f, "%63s", buf) != 1 || strcmp(buf, word) != 0) die("model text: expected", word);
}

static void read_doubles(FILE *f, double *out, int n, const char *what) {
    for (int i = 0; i < n; i++)
        if (fscanf(f, "%lf", &out[i]) != 1) die("model text: bad number in", what);
}

static int read_int(FILE *f, const char *what) {
    int v;
    if (fscanf(f, "%d", &v) != 1) die("model text: bad integer in", what);
    return v;
}

static void read_model(const char *path, Model *m) {
    FILE *f = fopen(path, "r");
    if (!f) die("cannot open model text", path);
    double w[6], s[4], pd[3];
    expect(f, "world");
    read_doubles(f, m->gravity, 3, "world");
    read_doubles(f, w, 4, "world");
    m->erp = w[0], m->cfm = w[1], m->fudge = w[2], m->dt = w[3];
    expect(f, "surface");
    read_doubles(f, s, 4, "surface");
    m->mu = s[0], m->bounce = s[1], m->bounce_vel = s[2], m->soft_cfm = s[3];
    m->max_contacts = read_int(f, "surface");
    expect(f, "pd");
    read_doubles(f, pd, 3, "pd");
    m->kp = pd[0], m->kd = pd[1], m->tau_max = pd[2];
    expect(f, "base_height");
    read_doubles(f, &m->base_height, 1, "base_height");
    expect(f, "links");
    m->n_links = read_int(f, "links");
    if (m->n_links < 1 || m->n_links > MAX_LINKS) die("model text: bad link count", NULL);
    for (int k = 0; k < m->n_links; k++) {
        Link *l = &m->links[k];
        l->shape = read_int(f, "link");
        read_doubles(f, l->size, 3, "link");
        read_doubles(f, &l->mass, 1, "link");
        read_doubles(f, l->pos, 3, "link");
        read_doubles(f, l->quat, 4, "link");
        l->mass_axis = read_int(f, "link");
    }
    expect(f, "joints");
    m->n_joints = read_int(f, "joints");
    if (m->n_joints < 1 || m->n_joints > MAX_JOINTS) die("model text: bad joint count", NULL);
    for (int i = 0; i < m->n_joints; i++) {
        Joint *j = &m->joints[i];
        j->parent = read_int(f, "joint");
        j->child = read_int(f, "joint");
        read_doubles(f, j->axis, 3, "joint");
        read_doubles(f, j->anchor, 3, "joint");
        j->limited = read_int(f, "joint");
        read_doubles(f, &j->lo, 1, "joint");
        read_doubles(f, &j->hi, 1, "joint");
    }
    fclose(f); /* the "pose" lines (joint angles) are not needed: POSES_TXT has the link poses */
}

/* Per-link world position (3) and quaternion (4) of the pose named `name`. */
static void read_pose(const char *path, const char *name, int n_links, double out[][7]) {
    FILE *f = fopen(path, "r");
    if (!f) die("cannot open pose file", path);
    char word[64], pname[256];
    int n;
    while (fscanf(f, "%63s %255s %d", word, pname, &n) == 3) {
        if (strcmp(word, "pose") != 0) die("pose file: expected", "pose");
        if (n != n_links) die("pose file: link count differs from the model for", pname);
        for (int k = 0; k < n; k++)
            if (fscanf(f, "%lf %lf %lf %lf %lf %lf %lf", &out[k][0], &out[k][1], &out[k][2],
                       &out[k][3], &out[k][4], &out[k][5], &out[k][6]) != 7)
                die("pose file: bad line in", pname);
        if (strcmp(pname, name) == 0) {
            fclose(f);
            return;
        }
    }
    die("pose not found in the pose file", name);
}

static double *read_targets(const char *path, int n_joints, long *n_rows) {
    FILE *f = fopen(path, "rb");
    if (!f) die("cannot open targets", path);
    fseek(f, 0, SEEK_END);
    long bytes = ftell(f);
    fseek(f, 0, SEEK_SET);
    long row = (long)sizeof(double) * n_joints;
    if (bytes <= 0 || bytes % row != 0) die("targets: size is not a multiple of a row", path);
    *n_rows = bytes / row;
    double *t = malloc((size_t)bytes);
    if (!t || fread(t, 1, (size_t)bytes, f) != (size_t)bytes) die("targets: read failed", path);
    fclose(f);
    return t;
}

static void set_mass(dBodyID body, const Link *l) {
    dMass mass;
    dMassSetZero(&mass); /* PyODE's ode.Mass() */
    if (l->shape == 0)
        dMassSetBox(&mass, 1000.0, l->size[0], l->size[1], l->size[2]);
    else if (l->shape == 1)
        dMassSetSphere(&mass, 1000.0, l->size[0]);
    else
        dMassSetCapsule(&mass, 1000.0, l->mass_axis, l->size[0], l->size[1]);
    dMassAdjust(&mass, l->mass);
    dBodySetMass(body, &mass);
}

static dGeomID create_geom(dSpaceID space, const Link *l) {
    if (l->shape == 0) return dCreateBox(space, l->size[0], l->size[1], l->size[2]);
    if (l->shape == 1) return dCreateSphere(space, l->size[0]);
    return dCreateCapsule(space, l->size[0], l->size[1]);
}

static int joined(const Model *m, int a, int b) {
    for (int i = 0; i < m->n_joints; i++) {
        const Joint *j = &m->joints[i];
        if ((j->parent == a && j->child == b) || (j->parent == b && j->child == a)) return 1;
    }
    return 0;
}

/* Simulator._build: world, links (body + mass + geom, in model order), hinges, floor. */
static void build(const Model *m, Sim *s) {
    int n = m->n_links;
    unsigned long floor_bit = 1UL << n, wall_bit = 1UL << (n + 1);
    s->world = dWorldCreate();
    dWorldSetGravity(s->world, m->gravity[0], m->gravity[1], m->gravity[2]);
    dWorldSetERP(s->world, m->erp);
    dWorldSetCFM(s->world, m->cfm); /* before the joints: their stop ERP/CFM copy the world's */
    s->space = dSimpleSpaceCreate(0);
    for (int k = 0; k < n; k++) {
        const Link *l = &m->links[k];
        dBodyID body = dBodyCreate(s->world);
        dGeomID geom = create_geom(s->space, l);
        set_mass(body, l);
        dBodySetPosition(body, l->pos[0], l->pos[1], l->pos[2] + m->base_height);
        dBodySetQuaternion(body, l->quat);
        dGeomSetBody(geom, body);
        unsigned long collide = floor_bit | wall_bit;
        for (int other = 0; other < n; other++)
            if (other != k && !joined(m, k, other)) collide |= 1UL << other;
        dGeomSetCategoryBits(geom, 1UL << k);
        dGeomSetCollideBits(geom, collide);
        s->bodies[k] = body;
        s->geoms[k] = geom;
    }
    for (int i = 0; i < m->n_joints; i++) {
        const Joint *j = &m->joints[i];
        dJointID h = dJointCreateHinge(s->world, 0);
        dJointAttach(h, s->bodies[j->parent], s->bodies[j->child]);
        dJointSetHingeAnchor(h, j->anchor[0], j->anchor[1], j->anchor[2] + m->base_height);
        dJointSetHingeAxis(h, j->axis[0], j->axis[1], j->axis[2]);
        if (j->limited) {
            dJointSetHingeParam(h, P_LO_STOP, j->lo);
            dJointSetHingeParam(h, P_HI_STOP, j->hi);
        }
        dJointSetHingeParam(h, P_FUDGE, m->fudge);
        s->joints[i] = h;
    }
    s->floor = dCreatePlane(s->space, 0.0, 0.0, 1.0, 0.0);
    dGeomSetCategoryBits(s->floor, floor_bit);
    dGeomSetCollideBits(s->floor, (1UL << n) - 1);
    s->group = dJointGroupCreate(0);
    memset(&s->surface, 0, sizeof s->surface); /* PyODE's Contact(): zeroed, then set below */
    s->surface.surface.mode = dContactBounce | dContactSoftCFM;
    s->surface.surface.mu = m->mu < 0 ? dInfinity : m->mu;
    s->surface.surface.bounce = m->bounce;
    s->surface.surface.bounce_vel = m->bounce_vel;
    s->surface.surface.soft_cfm = m->soft_cfm;
    s->max_contacts = m->max_contacts;
    s->contacts = 0;
}

/* Simulator.reset: impose the pose's link positions and quaternions. */
static void impose_pose(const Model *m, Sim *s, double pose[][7]) {
    for (int k = 0; k < m->n_links; k++) {
        dBodySetPosition(s->bodies[k], pose[k][0], pose[k][1], pose[k][2]);
        dBodySetQuaternion(s->bodies[k], &pose[k][3]);
    }
}

static void near_callback(void *data, dGeomID g1, dGeomID g2) {
    Sim *s = data;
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
}

static void pd_torques(const Model *m, Sim *s, const double *target) {
    for (int i = 0; i < m->n_joints; i++) {
        dJointID h = s->joints[i];
        double tau = m->kp * (target[i] - dJointGetHingeAngle(h)) - m->kd * dJointGetHingeAngleRate(h);
        if (tau > m->tau_max)
            tau = m->tau_max;
        else if (tau < -m->tau_max)
            tau = -m->tau_max;
        dJointAddHingeTorque(h, tau);
    }
}

/* Simulator.step_control(target, substeps). */
static void step_control(const Model *m, Sim *s, const double *target, int substeps, int quick) {
    for (int k = 0; k < substeps; k++) {
        dSpaceCollide(s->space, s, near_callback);
        pd_torques(m, s, target);
        if (quick)
            dWorldQuickStep(s->world, m->dt);
        else
            dWorldStep(s->world, m->dt);
        dJointGroupEmpty(s->group);
    }
}

static double now_s(clockid_t clock) {
    struct timespec t;
    clock_gettime(clock, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static void print_vec(const char *key, const dReal *v, int n, int last) {
    printf("\"%s\": [", key);
    for (int i = 0; i < n; i++) { /* NaN: JSON-ish token that Python's json accepts */
        if (isfinite(v[i]))
            printf("%.17g", v[i]);
        else
            printf("%s", isnan(v[i]) ? "NaN" : (v[i] > 0 ? "Infinity" : "-Infinity"));
        printf("%s", i + 1 < n ? ", " : "");
    }
    printf("]%s", last ? "" : ", ");
}

static void print_result(const Model *m, const Sim *s, double us, double cpu_us, double cps,
                         long steps) {
    printf("{\"us_per_step\": %.6f, \"cpu_us_per_step\": %.6f, ", us, cpu_us);
    printf("\"contacts_per_step\": %.6f, \"steps\": %ld, ", cps, steps);
    printf("\"contacts\": %ld, \"bodies\": [", s->contacts);
    for (int k = 0; k < m->n_links; k++) {
        dBodyID b = s->bodies[k];
        printf("{");
        print_vec("pos", dBodyGetPosition(b), 3, 0);
        print_vec("quat", dBodyGetQuaternion(b), 4, 0);
        print_vec("vel", dBodyGetLinearVel(b), 3, 0);
        print_vec("avel", dBodyGetAngularVel(b), 3, 1);
        printf("}%s", k + 1 < m->n_links ? ", " : "");
    }
    printf("]}\n");
}

int main(int argc, char **argv) {
    if (argc != 9)
        die("usage", "sim_c MODEL_TXT POSES_TXT TARGETS_BIN POSE step|quick QUICK_ITERS WARMUP "
                     "SUBSTEPS");
    int quick = strcmp(argv[5], "quick") == 0;
    if (!quick && strcmp(argv[5], "step") != 0) die("step function must be step or quick", argv[5]);
    int iters = atoi(argv[6]), substeps = atoi(argv[8]);
    long warmup = atol(argv[7]), n_rows;
    if (iters < 1 || substeps < 1 || warmup < 0) die("bad QUICK_ITERS, WARMUP or SUBSTEPS", NULL);
    static Model m;
    static Sim s;
    static double pose[MAX_LINKS][7];
    read_model(argv[1], &m);
    read_pose(argv[2], argv[4], m.n_links, pose);
    double *targets = read_targets(argv[3], m.n_joints, &n_rows);
    if (warmup >= n_rows) die("WARMUP must be smaller than the number of target rows", NULL);

    dInitODE();
    build(&m, &s);
    impose_pose(&m, &s, pose);
    dRandSetSeed(0); /* QuickStep reorders constraints with ODE's global RNG; Python sets it too */
    if (quick) dWorldSetQuickStepNumIterations(s.world, iters);
    for (long r = 0; r < warmup; r++) step_control(&m, &s, targets + r * m.n_joints, substeps, quick);
    long contacts0 = s.contacts;
    double t0 = now_s(CLOCK_MONOTONIC), c0 = now_s(CLOCK_THREAD_CPUTIME_ID);
    for (long r = warmup; r < n_rows; r++)
        step_control(&m, &s, targets + r * m.n_joints, substeps, quick);
    double elapsed = now_s(CLOCK_MONOTONIC) - t0, cpu = now_s(CLOCK_THREAD_CPUTIME_ID) - c0;
    long steps = (n_rows - warmup) * substeps;
    print_result(&m, &s, 1e6 * elapsed / (double)steps, 1e6 * cpu / (double)steps,
                 (double)(s.contacts - contacts0) / (double)steps, steps);
    free(targets);
    dJointGroupDestroy(s.group);
    dSpaceDestroy(s.space);
    dWorldDestroy(s.world);
    dCloseODE();
    return 0;
}
