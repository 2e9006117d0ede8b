/* The quadruple-tank process as an FMI 2.0 co-simulation FMU.
 *
 * K. H. Johansson, "The quadruple-tank process: a multivariable laboratory process with
 * an adjustable zero", IEEE Trans. Control Systems Technology 8(3):456-465, 2000,
 * Eq. (1), parameters of Table I and the minimum-phase setting P- of Table II:
 *
 *   dh1/dt = (-a1 sqrt(2 g h1) + a3 sqrt(2 g h3) + gamma1 k1 v1) / A1
 *   dh2/dt = (-a2 sqrt(2 g h2) + a4 sqrt(2 g h4) + gamma2 k2 v2) / A2
 *   dh3/dt = (-a3 sqrt(2 g h3) + (1 - gamma2) k2 v2) / A3
 *   dh4/dt = (-a4 sqrt(2 g h4) + (1 - gamma1) k1 v1) / A4
 *
 * Two pump voltages v1, v2 [V] in, the two lower levels h1, h2 [cm] out (a 2x2 plant with
 * four states). Levels are in cm (the paper's sensor gain kc = 0.5 V/cm is left out).
 * Each communication step of length H is integrated with n = ceil(H / dt_max) classical
 * Runge-Kutta steps of H / n; a level cannot fall below an empty tank.
 *
 * The Python twin examples/fmu/twin.py performs the same floating-point operations in
 * the same order. Compile without floating-point contraction (-ffp-contract=off) so that
 * no fused multiply-add changes a rounding: then both give the same numbers bit for bit.
 */

#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#define GUID "{6b1f9a8e-2c41-4d7a-9a43-7e0c5f2b1d10}"

/* value references, as in modelDescription.xml */
enum { V1, V2, H1, H2, H3, H4, A1, A2, A3, A4, a1, a2, a3, a4, K1, K2, GAMMA1, GAMMA2,
       G, DT_MAX, NVARS };

static const double START[NVARS] = {
    0.0, 0.0,                    /* v1, v2 [V] */
    0.0, 0.0, 0.0, 0.0,          /* h1..h4 [cm]: empty tanks, at rest under v = 0 */
    28.0, 32.0, 28.0, 32.0,      /* A1..A4 [cm^2] (Table I) */
    0.071, 0.057, 0.071, 0.057,  /* a1..a4 [cm^2] (Table I) */
    3.33, 3.35,                  /* k1, k2 [cm^3/(V s)] (Table II, P-) */
    0.70, 0.60,                  /* gamma1, gamma2 (Table II, P-) */
    981.0,                       /* g [cm/s^2] */
    0.5                          /* dt_max [s]: longest internal integration step */
};

enum { INSTANTIATED, INITIALISATION, STEPPING, TERMINATED, FAILED };

typedef struct {
    double r[NVARS];
    int mode;
    char name[128];
    const fmi2CallbackFunctions *cb;
} Model;

static void logError(Model *m, const char *msg) {
    if (m && m->cb && m->cb->logger)
        m->cb->logger(m->cb->componentEnvironment, m->name, fmi2Error, "error", msg);
}

static double pos(double x) { return x > 0.0 ? x : 0.0; }

/* the right-hand side of Eq. (1); x = (h1, h2, h3, h4) */
static void deriv(const double *r, const double *x, double *d) {
    double q1 = r[a1] * sqrt(2.0 * r[G] * pos(x[0]));
    double q2 = r[a2] * sqrt(2.0 * r[G] * pos(x[1]));
    double q3 = r[a3] * sqrt(2.0 * r[G] * pos(x[2]));
    double q4 = r[a4] * sqrt(2.0 * r[G] * pos(x[3]));
    d[0] = (-q1 + q3 + r[GAMMA1] * r[K1] * r[V1]) / r[A1];
    d[1] = (-q2 + q4 + r[GAMMA2] * r[K2] * r[V2]) / r[A2];
    d[2] = (-q3 + (1.0 - r[GAMMA2]) * r[K2] * r[V2]) / r[A3];
    d[3] = (-q4 + (1.0 - r[GAMMA1]) * r[K1] * r[V1]) / r[A4];
}

/* one classical Runge-Kutta step of length h on the levels r[H1..H4] */
static void rk4(double *r, double h) {
    double *x = r + H1, k1[4], k2[4], k3[4], k4[4], y[4];
    int i;
    deriv(r, x, k1);
    for (i = 0; i < 4; i++) y[i] = x[i] + 0.5 * h * k1[i];
    deriv(r, y, k2);
    for (i = 0; i < 4; i++) y[i] = x[i] + 0.5 * h * k2[i];
    deriv(r, y, k3);
    for (i = 0; i < 4; i++) y[i] = x[i] + h * k3[i];
    deriv(r, y, k4);
    for (i = 0; i < 4; i++)
        x[i] = pos(x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]));
}

/* ------------------------------------------------------------ FMI 2.0 functions */
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n,
                               const fmi2String cat[]) { return fmi2OK; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String resources, const fmi2CallbackFunctions *cb,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    Model *m;
    if (type != fmi2CoSimulation || !guid || strcmp(guid, GUID) != 0) return NULL;
    m = (Model *)calloc(1, sizeof(Model));
    if (!m) return NULL;
    memcpy(m->r, START, sizeof(START));
    m->mode = INSTANTIATED;
    strncpy(m->name, name ? name : "", sizeof(m->name) - 1);   /* the caller's string may not live on */
    m->cb = cb;
    return m;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDefined, fmi2Real tol,
                               fmi2Real start, fmi2Boolean stopDefined, fmi2Real stop) {
    return ((Model *)c)->mode == INSTANTIATED ? fmi2OK : fmi2Error;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    Model *m = (Model *)c;
    if (m->mode != INSTANTIATED) return fmi2Error;
    m->mode = INITIALISATION;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Model *m = (Model *)c;
    if (m->mode != INITIALISATION) return fmi2Error;
    if (m->r[DT_MAX] <= 0.0) { logError(m, "dt_max must be > 0"); m->mode = FAILED; return fmi2Error; }
    m->mode = STEPPING;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) { ((Model *)c)->mode = TERMINATED; return fmi2OK; }

fmi2Status fmi2Reset(fmi2Component c) {
    Model *m = (Model *)c;
    memcpy(m->r, START, sizeof(START));
    m->mode = INSTANTIATED;
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       fmi2Real value[]) {
    Model *m = (Model *)c;
    size_t i;
    for (i = 0; i < n; i++) {
        if (vr[i] >= NVARS) return fmi2Error;
        value[i] = m->r[vr[i]];
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       const fmi2Real value[]) {
    Model *m = (Model *)c;
    size_t i;
    for (i = 0; i < n; i++) {
        if (vr[i] >= NVARS) return fmi2Error;
        /* after initialisation only the inputs may change */
        if (m->mode == STEPPING && vr[i] != V1 && vr[i] != V2) {
            logError(m, "only v1 and v2 can be set after initialisation");
            return fmi2Error;
        }
        m->r[vr[i]] = value[i];
    }
    return fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real H, fmi2Boolean noSetPrior) {
    Model *m = (Model *)c;
    int k, n;
    double h;
    if (m->mode != STEPPING) return fmi2Error;
    if (!(H > 0.0)) { logError(m, "the communication step must be > 0"); return fmi2Error; }
    n = (int)ceil(H / m->r[DT_MAX]);
    h = H / n;
    for (k = 0; k < n; k++) rk4(m->r, h);
    return fmi2OK;
}

/* what this model does not offer */
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          fmi2Integer v[]) { return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          fmi2Boolean v[]) { return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         fmi2String v[]) { return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          const fmi2Integer v[]) { return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          const fmi2Boolean v[]) { return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         const fmi2String v[]) { return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { return fmi2Error; }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) {
    return fmi2Error; }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) {
    return fmi2Error; }
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n,
                                   fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[],
                                        size_t nu, const fmi2ValueReference k[], size_t nk,
                                        const fmi2Real dk[], fmi2Real du[]) {
    return fmi2Error; }
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t n, const fmi2Integer order[],
                                       const fmi2Real value[]) { return fmi2Error; }
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t n, const fmi2Integer order[],
                                        fmi2Real value[]) { return fmi2Error; }
fmi2Status fmi2CancelStep(fmi2Component c) { return fmi2Error; }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) {
    return fmi2Discard; }
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) {
    return fmi2Discard; }
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) {
    return fmi2Discard; }
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) {
    return fmi2Discard; }
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) {
    return fmi2Discard; }
