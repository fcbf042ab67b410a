/*
 * cosimulation.c - the FMI core shared by the FMI 2.0 and FMI 3.0 faces
 * (fmi2Functions.c, fmi3Functions.c) of every rnsfmu FMU; see cosimulation.h.
 *
 * The model is data: model_config.h gives the variable table, the sizes and the
 * names of the CasADi-generated functions
 *     init(p) -> x0,   step(x, u, p, t, h) -> x_next,   output(x, u, p, t) -> y
 * plus two forward-mode derivative functions of the outputs
 *     dder(x, u, p, t, du, dp) -> dy   (x held: communication points)
 *     dder0(x, u, p, t, du, dp) -> dy  (x = init(p): initialization mode)
 * and, with Model Exchange (CFG_HAS_ME), deriv(x, u, p, t) -> dx_c/dt,
 * update(x, u, p, t) -> x (the discrete states x[NXC ..]) and the forward
 * derivatives of [dx_c/dt; y] (me_dder, me_dder0).
 * A doStep of length H takes n = ceil(H / h_max - 1e-9) equal substeps, h_max
 * being the value of the substep parameter (one substep when there is none).
 * The work of one doStep is bounded: n > RNS_MAX_SUBSTEPS (1e6) is refused
 * before anything is computed (RNS_DISCARD), the state left at t0,
 * last_successful_time = t0; the master takes smaller communication steps.
 *
 * Rules kept here, for both faces:
 * - no global mutable state: everything lives in the instance, allocated with
 *   the allocator the face gives (FMI 2.0: the importer's allocateMemory; FMI
 *   3.0: calloc), as are FMU state copies; several instances per process are
 *   independent;
 * - a call out of order, a wrong value reference, a non-finite value, ...
 *   returns RNS_ERROR with a logged reason and leaves the instance as it was
 *   ("usage errors"); a failure of the model itself (non-finite result) returns
 *   RNS_ERROR and moves the instance to the error state, from which the faces
 *   accept only reset, free, getters and the FMU-state functions;
 * - values are checked against the variable table: finite, Integer integral,
 *   Boolean 0/1, within min/max (inclusive, from modelDescription.xml) for
 *   parameters and inputs, in the setters (all elements first, then applied:
 *   the faces), at the end of initialization, and in every FMU state restored
 *   or deserialized (which also checks times, flags and the state-machine
 *   state, check_data);
 * - an instance carries a tag per FMU and FMI version, face->instance_magic ^
 *   CFG_GUID_HASH: all FMUs share this code, and the handle of another FMU's
 *   instance (another layout) is refused before anything else of it is read.
 *   FMU states carry the GUID hash and their owner instance, and are kept in a
 *   doubly linked list of that instance; freeing the instance frees the ones
 *   still open;
 * - never crash the importer: NULL pointers and sizes are checked;
 * - errors and warnings are logged whatever loggingOn says (log_enabled).
 */
#include <math.h>
#include <stddef.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#include "cosimulation.h"

#define RNS_TIME_TOL_REL 1e-9
#define RNS_TIME_TOL_ABS 1e-12
#define RNS_MAX_SUBSTEPS 1000000.0

RNS_STATIC_ASSERT(CFG_SZ_ARG >= 6, sz_arg_min);
RNS_STATIC_ASSERT(CFG_SZ_RES >= 1, sz_res_min);
RNS_STATIC_ASSERT(sizeof(double) == 8, double_is_64_bit);
RNS_STATIC_ASSERT(NXC <= NX && NXC >= 0 && NZ == 0, me_sizes);
/* the instance tag face->instance_magic ^ CFG_GUID_HASH differs from the bare magic */
RNS_STATIC_ASSERT(CFG_GUID_HASH != 0ul, tag_per_fmu);

static const CfgVariable cfg_vars[CFG_DIM(NV)] = CFG_VARIABLES;
#if NXC > 0
static const unsigned int cfg_state_vrs[NXC] = CFG_STATE_VRS;
static const char *const cfg_der_names[NXC] = CFG_DER_NAMES;
#endif
static const char *const log_category_names[] = {"logStatusError", "logStatusWarning", "logCalls"};
#define N_LOG_CATEGORIES 3

/* An FMU state copy. guid_hash refuses a state of another FMU (magic and
 * guid_hash come first in every FMU's Snapshot), owner one of another instance
 * of this FMU. prev/next: the owner's list of open states, freed with the
 * instance. The pointers are here, ModelData stays plain. */
struct Snapshot {
    unsigned int magic;
    unsigned long guid_hash;
    const RnsInstance *owner;
    Snapshot *prev, *next;
    ModelData d;
};

/* ------------------------------------------------------------ logging */

/* Which messages reach the logger. FMI 2.0 section 2.1.5 (and FMI 3.0 section
 * 2.3.1) says of loggingOn that "debug logging is enabled" when it is true and
 * "switched off" otherwise, and of the logger callback that it is called by the
 * FMU "usually if an fmi2XXX function does not behave as desired". We read
 * "debug logging" as the optional diagnostic output, here the trace of calls
 * (category logCalls), and the reason of a refused or failed call (status
 * Warning, Discard, Error) as the report the logger exists for, which is not
 * debug output: errors and warnings are passed to the logger whatever loggingOn
 * and the selected categories say (as the Modelica Reference-FMUs do), so that
 * an importer that leaves loggingOn false (the default of many tools) still
 * learns why a call returned an error. loggingOn and the categories of
 * SetDebugLogging govern the rest (logCalls). logStatusError and
 * logStatusWarning are accepted by SetDebugLogging but are always on. A NULL
 * logger callback silences everything. */
static int log_enabled(const RnsInstance *S, unsigned int category)
{
    if (S == NULL || S->logger == NULL)
        return 0;
    if (category == RNS_LOG_ERROR || category == RNS_LOG_WARNING)
        return 1;
    return S->logging_on && (S->log_categories & category);
}

void rns_log(RnsInstance *S, int status, unsigned int category, const char *fmt, ...)
{
    char msg[RNS_MSG_MAX];
    va_list ap;
    int idx = category == RNS_LOG_ERROR ? 0 : category == RNS_LOG_WARNING ? 1 : 2;
    if (!log_enabled(S, category))
        return;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    S->face->emit(S, status, log_category_names[idx], msg);
}

RnsStatus rns_set_debug_logging(RnsInstance *S, const char *fname, int logging_on, size_t n_categories,
                                const char *const categories[])
{
    size_t i;
    unsigned int mask = 0;
    if (rns_null(S, fname, categories, n_categories, "categories"))
        return RNS_ERROR;
    for (i = 0; i < n_categories; i++) {
        int k, found = 0;
        if (categories[i] == NULL) {
            LOG_ERR(S, "%s: category %u is NULL", fname, (unsigned)i);
            return RNS_ERROR;
        }
        for (k = 0; k < N_LOG_CATEGORIES; k++)
            if (strcmp(categories[i], log_category_names[k]) == 0) {
                mask |= 1u << k;
                found = 1;
            }
        if (!found) {
            LOG_ERR(S, "%s: unknown log category '%s'", fname, categories[i]);
            return RNS_ERROR;
        }
    }
    /* nCategories = 0 means all categories. */
    if (n_categories == 0)
        mask = RNS_LOG_ERROR | RNS_LOG_WARNING | RNS_LOG_CALLS;
    if (logging_on) {
        S->logging_on = 1;
        S->log_categories |= mask;
    } else {
        S->log_categories &= ~mask;
        if (n_categories == 0)
            S->logging_on = 0;
    }
    return RNS_OK;
}

/* ------------------------------------------------------------ helpers */

static const char *state_name(const RnsInstance *S, int state)
{
    int i;
    for (i = 0; i < RNS_N_STATES; i++)
        if (state == (1 << i) && S->face->state_names[i] != NULL)
            return S->face->state_names[i];
    return "unknown";
}

static int is_one_state(unsigned long st)
{
    return st != 0 && (st & ~(unsigned long)ST_ANY) == 0 && (st & (st - 1ul)) == 0;
}

const char *rns_kind_name(CfgKind kind)
{
    return kind == CFG_KIND_PARAMETER ? "parameter" : kind == CFG_KIND_INPUT ? "input"
           : kind == CFG_KIND_OUTPUT ? "output" : "derivative";
}

static unsigned int instance_tag(const RnsFace *face)
{
    return (unsigned int)((face->instance_magic ^ CFG_GUID_HASH) & 0xffffffffu);
}

RnsInstance *rns_get_instance(const RnsFace *face, void *c)
{
    RnsInstance *S = (RnsInstance *)c;
    if (S == NULL || S->magic != instance_tag(face))
        return NULL;
    return S;
}

int rns_allowed(RnsInstance *S, const char *fname, int mask)
{
    if (S->d.state & mask)
        return 1;
    LOG_ERR(S, "%s: not allowed in state %s (%s section %s)", fname, state_name(S, S->d.state),
            S->face->version, S->me ? S->face->section_me : S->face->section_cs);
    return 0;
}

RnsInstance *rns_begin(const RnsFace *face, void *c, const char *fname, int mask, int want_me)
{
    RnsInstance *S = rns_get_instance(face, c);
    if (S == NULL)
        return NULL;
    LOG_CALL(S, "%s", fname);
    if (want_me >= 0 && S->me != want_me) {
        LOG_ERR(S, "%s: a %s function, but this instance is %s", fname, want_me ? face->me_name : face->cs_name,
                S->me ? face->me_name : face->cs_name);
        return NULL;
    }
    return rns_allowed(S, fname, mask) ? S : NULL;
}

int rns_null(RnsInstance *S, const char *fname, const void *ptr, size_t n, const char *what)
{
    if (n > 0 && ptr == NULL) {
        LOG_ERR(S, "%s: %s is NULL", fname, what);
        return 1;
    }
    return 0;
}

int rns_size_differs(RnsInstance *S, const char *fname, size_t n, size_t want, const char *what)
{
    if (n != want) {
        LOG_ERR(S, "%s: %s = %u, this FMU has %u", fname, what, (unsigned)n, (unsigned)want);
        return 1;
    }
    return 0;
}

static unsigned long guid_hash(void)
{
    /* FNV-1a, 32 bit (unsigned long is at least 32 bit in C99). */
    const unsigned char *s = (const unsigned char *)CFG_GUID;
    unsigned long h = 2166136261ul;
    while (*s) {
        h ^= *s++;
        h = (h * 16777619ul) & 0xfffffffful;
    }
    return h;
}

static int all_finite(const double *v, int n)
{
    int i;
    for (i = 0; i < n; i++)
        if (!isfinite(v[i]))
            return 0;
    return 1;
}

int rns_call(RnsInstance *S, CasadiFn fn, int n_in, const double *const in[], int n_out, double *const out[])
{
    int i;
    for (i = 0; i < n_in && (size_t)i < S->n_arg; i++)
        S->arg[i] = in[i];
    for (i = 0; i < n_out && (size_t)i < S->n_res; i++)
        S->res[i] = out[i];
    for (; (size_t)i < S->n_res && i < 3; i++)
        S->res[i] = NULL; /* an output not asked for */
    return fn(S->arg, S->res, S->iw, S->w, 0);
}

/* fn(x, u, p, t) -> out, the common shape of the model's functions. */
static int call_xupt(RnsInstance *S, CasadiFn fn, const double *x, double *out)
{
    const double *in[4];
    double *res[1];
    in[0] = x; in[1] = S->d.u; in[2] = S->d.p; in[3] = &S->d.time;
    res[0] = out;
    return rns_call(S, fn, 4, in, 1, res);
}

/* y (and its fast part) no longer equals the outputs at the current x, u, p, time */
static void outputs_changed(RnsInstance *S)
{
    S->d.y_valid = 0;
    S->y_fast_valid = 0;
}

static void set_start_values(RnsInstance *S)
{
    int i;
    memset(&S->d, 0, sizeof S->d);
    S->y_fast_valid = 0;
    for (i = 0; i < NV; i++) {
        const CfgVariable *v = &cfg_vars[i];
        if (v->kind == CFG_KIND_PARAMETER)
            S->d.p[v->index] = v->start;
        else if (v->kind == CFG_KIND_INPUT)
            S->d.u[v->index] = v->start;
    }
    S->d.state = ST_INSTANTIATED;
}

/* --------------------------------------------------- create, destroy */

/* The tables of model_config.h: value references, ranges, state rows, the GUID
 * hash. 0 (logged) when corrupt. */
static int tables_ok(RnsInstance *S, const char *fname)
{
    size_t i;
#if NXC > 0
    for (i = 0; i < (size_t)NXC; i++) {
        CfgVariable *v = &S->ders[i];
        v->vr = (unsigned int)(NV + i);
        v->kind = CFG_KIND_DERIVATIVE;
        v->index = (unsigned int)i;
        v->type = CFG_TYPE_REAL;
        v->variability = CFG_VAR_CONTINUOUS;
        v->start = 0.0;
        v->min = -HUGE_VAL;
        v->max = HUGE_VAL;
        v->name = cfg_der_names[i];
        if (cfg_state_vrs[i] >= (unsigned int)NV || cfg_vars[cfg_state_vrs[i]].kind != CFG_KIND_OUTPUT) {
            LOG_ERR(S, "%s: corrupt state table (state %u)", fname, (unsigned)i);
            return 0;
        }
    }
#endif
    for (i = 0; i < (size_t)NV; i++)
        if (cfg_vars[i].vr != i || !(cfg_vars[i].min <= cfg_vars[i].max)) {
            LOG_ERR(S, "%s: corrupt variable table (row %u)", fname, (unsigned)i);
            return 0;
        }
    if (guid_hash() != CFG_GUID_HASH) {
        LOG_ERR(S, "%s: CFG_GUID_HASH does not match CFG_GUID (corrupt model_config.h)", fname);
        return 0;
    }
    return 1;
}

/* An offset rounded up to the alignment of every type of the work arrays. */
typedef union {
    double d;
    casadi_int i;
    void *p;
    long double ld;
} RnsAlign;
#define RNS_ROUND(n) ((((n) + sizeof(RnsAlign) - 1) / sizeof(RnsAlign)) * sizeof(RnsAlign))

RnsInstance *rns_instantiate(const RnsFace *face, const char *fname, const char *name, int me, int logging_on,
                             RnsLogger logger, void *env, RnsAllocate allocate_memory, RnsRelease free_memory,
                             const RnsWorkSizes *sizes, const char **why)
{
    RnsInstance *S;
    size_t i, off_arg, off_res, off_iw, off_w, total;
    size_t n_arg = CFG_MAX(sizes->arg, (size_t)CFG_SZ_ARG), n_res = CFG_MAX(sizes->res, (size_t)3);
    size_t n_iw = CFG_MAX(sizes->iw, (size_t)CFG_SZ_IW), n_w = CFG_MAX(sizes->w, (size_t)CFG_SZ_W);
    unsigned char *base;
    *why = NULL;
    off_arg = RNS_ROUND(sizeof(RnsInstance));
    off_res = off_arg + RNS_ROUND(sizeof(const casadi_real *) * CFG_DIM(n_arg));
    off_iw = off_res + RNS_ROUND(sizeof(casadi_real *) * CFG_DIM(n_res));
    off_w = off_iw + RNS_ROUND(sizeof(casadi_int) * CFG_DIM(n_iw));
    total = off_w + sizeof(casadi_real) * CFG_DIM(n_w);
    base = (unsigned char *)allocate_memory(1, total);
    if (base == NULL) {
        *why = "out of memory";
        return NULL;
    }
    memset(base, 0, total);
    S = (RnsInstance *)base;
    S->magic = instance_tag(face);
    S->me = me;
    S->face = face;
    S->states = NULL;
    for (i = 0; i + 1 < RNS_NAME_MAX && name[i] != '\0'; i++)
        S->name[i] = name[i];
    S->name[i] = '\0';
    S->logger = logger;
    S->env = env;
    S->allocate_memory = allocate_memory;
    S->free_memory = free_memory;
    S->logging_on = logging_on ? 1 : 0;
    S->log_categories = RNS_LOG_ERROR | RNS_LOG_WARNING; /* logCalls: SetDebugLogging */
    S->arg = (const casadi_real **)(void *)(base + off_arg);
    S->res = (casadi_real **)(void *)(base + off_res);
    S->iw = (casadi_int *)(void *)(base + off_iw);
    S->w = (casadi_real *)(void *)(base + off_w);
    S->n_arg = n_arg;
    S->n_res = n_res;
    if (!tables_ok(S, fname)) {
        S->magic = 0;
        free_memory(S);
        return NULL;
    }
    set_start_values(S);
    LOG_CALL(S, "%s: %s", fname, CFG_MODEL_IDENTIFIER);
    return S;
}

static void free_snapshot(RnsInstance *S, Snapshot *s);

void rns_free_instance(RnsInstance *S)
{
    while (S->states != NULL) /* FMU states still open belong to the instance */
        free_snapshot(S, S->states);
    S->magic = 0;
    S->free_memory(S);
}

/* ---------------------------------------------------- state machine */

RnsStatus rns_setup_experiment(RnsInstance *S, const char *fname, double start_time, int stop_time_defined,
                               double stop_time)
{
    if (!isfinite(start_time) || (stop_time_defined && !isfinite(stop_time))) {
        LOG_ERR(S, "%s: startTime and stopTime must be finite", fname);
        return RNS_ERROR;
    }
    if (stop_time_defined && stop_time < start_time) {
        LOG_ERR(S, "%s: stopTime %g < startTime %g", fname, stop_time, start_time);
        return RNS_ERROR;
    }
    S->d.start_time = start_time;
    S->d.time = start_time;
    S->d.stop_time_defined = stop_time_defined ? 1 : 0;
    S->d.stop_time = stop_time_defined ? stop_time : 0.0;
    outputs_changed(S);
    return RNS_OK;
}

void rns_enter_initialization(RnsInstance *S)
{
    S->d.time = S->d.start_time;
    S->d.x_valid = 0;
    outputs_changed(S);
    S->d.state = ST_INIT_MODE;
}

/* Every parameter and input of d admissible? (the first problem is logged) */
static int check_values(RnsInstance *S, const char *fname, const ModelData *d)
{
    int i;
    for (i = 0; i < NV; i++) {
        const CfgVariable *v = &cfg_vars[i];
        if (v->kind == CFG_KIND_PARAMETER && !rns_check_value(S, fname, v, d->p[v->index]))
            return 0;
        if (v->kind == CFG_KIND_INPUT && !rns_check_value(S, fname, v, d->u[v->index]))
            return 0;
    }
    return 1;
}

RnsStatus rns_exit_initialization(RnsInstance *S, const char *fname)
{
    RnsStatus st;
    /* Defensive: never initialise from a value out of range (the setters
     * refuse them; this catches anything else). A usage error: the instance
     * stays in initializationMode, where the value can be set right. */
    if (!check_values(S, fname, &S->d)) {
        LOG_ERR(S, "%s: not initialised (a value is out of range)", fname);
        return RNS_ERROR;
    }
    st = rns_ensure_x(S, fname);
    if (st != RNS_OK) {
        S->d.state = ST_ERROR;
        return st;
    }
    S->d.last_successful_time = S->d.time;
    /* co-simulation: stepComplete (StepMode); Model Exchange: eventMode */
    S->d.state = S->me ? ST_EVENT_MODE : ST_STEP_COMPLETE;
    return RNS_OK;
}

void rns_set_state(RnsInstance *S, int state)
{
    S->d.state = state;
}

void rns_reset(RnsInstance *S)
{
    set_start_values(S);
}

/* ------------------------------------------------------- the model */

const CfgVariable *rns_row(unsigned long i)
{
    return i < (unsigned long)NV ? &cfg_vars[i] : NULL;
}

const CfgVariable *rns_der_row(const RnsInstance *S, unsigned long i)
{
#if NXC > 0
    if (i < (unsigned long)NXC)
        return &S->ders[i];
#else
    (void)S;
    (void)i;
#endif
    return NULL;
}

RnsStatus rns_ensure_x(RnsInstance *S, const char *fname)
{
    const double *in[1];
    double *out[1];
    if (S->d.x_valid || NX == 0) {
        S->d.x_valid = 1;
        return RNS_OK;
    }
    in[0] = S->d.p;
    out[0] = S->x_a;
    if (rns_call(S, CFG_FN_INIT, 1, in, 1, out) != 0) {
        LOG_ERR(S, "%s: the model's init function failed at t = %g", fname, S->d.time);
        return RNS_ERROR;
    }
    if (!all_finite(S->x_a, NX)) {
        LOG_ERR(S, "%s: the model's init function gave a non-finite state (NaN or Inf)", fname);
        return RNS_ERROR;
    }
    memcpy(S->d.x, S->x_a, sizeof(double) * NX);
    S->d.x_valid = 1;
    return RNS_OK;
}

/* 1 when reading output variable v needs more than the model's fast outputs (the first CFG_NY_FAST of y) */
int rns_output_needs_all(const CfgVariable *v)
{
    return v->kind == CFG_KIND_OUTPUT && v->index >= (unsigned int)CFG_NY_FAST;
}

/* The outputs in y: all of them (all != 0), or at least the first CFG_NY_FAST, computed by the model's cheaper
 * output_fast function when it has one and nothing else is asked for (its values are output's, bit for bit). */
RnsStatus rns_ensure_y(RnsInstance *S, const char *fname, int all)
{
    RnsStatus st;
    int n = NY, i;
    CasadiFn fn = CFG_FN_OUTPUT;
    if (S->d.y_valid || NY == 0 || (!all && S->y_fast_valid))
        return RNS_OK;
    st = rns_ensure_x(S, fname);
    if (st != RNS_OK)
        return st;
#ifdef CFG_FN_OUTPUT_FAST
    if (!all) {
        fn = CFG_FN_OUTPUT_FAST;
        n = CFG_NY_FAST;
    }
#endif
    if (call_xupt(S, fn, S->d.x, S->y_tmp) != 0) {
        LOG_ERR(S, "%s: the model's output function failed at t = %g", fname, S->d.time);
        return RNS_ERROR;
    }
    if (!all_finite(S->y_tmp, n)) {
        for (i = 0; i < NV; i++)
            if (cfg_vars[i].kind == CFG_KIND_OUTPUT && (int)cfg_vars[i].index < n &&
                !isfinite(S->y_tmp[cfg_vars[i].index]))
                break;
        LOG_ERR(S, "%s: the model gave a non-finite output %s at t = %g", fname,
                i < NV ? cfg_vars[i].name : "?", S->d.time);
        return RNS_ERROR;
    }
    memcpy(S->d.y, S->y_tmp, sizeof(double) * (size_t)n);
    if (n == NY)
        S->d.y_valid = 1;
    else
        S->y_fast_valid = 1;
    return RNS_OK;
}

RnsStatus rns_compute_xdot(RnsInstance *S, const char *fname)
{
#if NXC > 0
    int i;
    RnsStatus st = rns_ensure_x(S, fname);
    if (st != RNS_OK)
        return st;
    if (call_xupt(S, CFG_FN_DERIV, S->d.x, S->xdot) != 0) {
        LOG_ERR(S, "%s: the model's derivative function failed at t = %g", fname, S->d.time);
        return RNS_ERROR;
    }
    for (i = 0; i < NXC; i++)
        if (!isfinite(S->xdot[i])) {
            LOG_ERR(S, "%s: the model gave a non-finite %s at t = %.17g", fname, cfg_der_names[i], S->d.time);
            return RNS_ERROR;
        }
#else
    (void)S;
    (void)fname;
#endif
    return RNS_OK;
}

/* Why value cannot be the value of v, or NULL if it can: finite, Integer
 * integral and a 32-bit integer, Boolean 0/1, within [min, max]. */
static const char *value_problem(const RnsInstance *S, const CfgVariable *v, double value, char *buf,
                                 size_t n)
{
    if (!isfinite(value))
        return "is not finite";
    if (v->type == CFG_TYPE_INTEGER) {
        if (value != floor(value))
            return "is not an integer";
        if (!(value >= -2147483648.0 && value <= 2147483647.0)) {
            snprintf(buf, n, "does not fit an %s", S->face->int_type);
            return buf;
        }
    }
    if (v->type == CFG_TYPE_BOOLEAN && value != 0.0 && value != 1.0)
        return "is not a Boolean (0 or 1)";
    if (value < v->min || value > v->max)
        return "is outside its range [min, max]";
    return NULL;
}

int rns_check_value(RnsInstance *S, const char *fname, const CfgVariable *v, double value)
{
    char buf[64];
    const char *why = value_problem(S, v, value, buf, sizeof buf);
    if (why == NULL)
        return 1;
    if (S->face->type_names != NULL)
        LOG_ERR(S, "%s: %s %s = %.16g %s (%s, range [%.16g, %.16g])", fname, rns_kind_name(v->kind), v->name,
                value, why, S->face->type_names[v->type], v->min, v->max);
    else
        LOG_ERR(S, "%s: %s %s = %.16g %s (range [%.16g, %.16g])", fname, rns_kind_name(v->kind), v->name,
                value, why, v->min, v->max);
    return 0;
}

int rns_fixed_after_init(RnsInstance *S, const char *fname, const CfgVariable *v, const char *name)
{
    if (v->kind == CFG_KIND_PARAMETER && v->variability == CFG_VAR_FIXED &&
        !(S->d.state & (ST_INSTANTIATED | ST_INIT_MODE))) {
        LOG_ERR(S, "%s: %s is a fixed parameter and cannot be set after initialization", fname, name);
        return 1;
    }
    return 0;
}

double rns_get_row(const RnsInstance *S, const CfgVariable *v)
{
    switch (v->kind) {
    case CFG_KIND_PARAMETER: return S->d.p[v->index];
    case CFG_KIND_INPUT: return S->d.u[v->index];
    case CFG_KIND_DERIVATIVE: return S->xdot[v->index];
    default: return S->d.y[v->index];
    }
}

void rns_put_row(RnsInstance *S, const CfgVariable *v, double value)
{
    if (v->kind == CFG_KIND_PARAMETER) {
        S->d.p[v->index] = value;
        /* before initialization is over, x0 = init(p) depends on p */
        if (S->d.state & (ST_INSTANTIATED | ST_INIT_MODE))
            S->d.x_valid = 0;
    } else {
        S->d.u[v->index] = value;
    }
    outputs_changed(S);
}

int rns_derivative_mode(RnsInstance *S, const char *fname, const void *const arrays[4], const size_t sizes[4],
                        const char *const names[4])
{
    int i;
    for (i = 0; i < 4; i++)
        if (rns_null(S, fname, arrays[i], sizes[i], names[i]))
            return -1;
    return S->d.state == ST_INIT_MODE;
}

RnsStatus rns_forward(RnsInstance *S, const char *fname, int init_mode, const double **out)
{
    const double *in[6];
    double *res[1];
    CasadiFn fn;
    if (!init_mode && rns_ensure_x(S, fname) != RNS_OK)
        return RNS_ERROR;
    in[0] = S->d.x; in[1] = S->d.u; in[2] = S->d.p; in[3] = &S->d.time; in[4] = S->du; in[5] = S->dp;
    res[0] = S->dy;
    fn = init_mode ? CFG_FN_DDER0 : CFG_FN_DDER;
#if CFG_HAS_ME
    if (S->me) {
        res[0] = S->dz;
        fn = init_mode ? CFG_FN_ME_DDER0 : CFG_FN_ME_DDER;
        if (!init_mode) { /* (x, u, p, t, dx, du) */
            in[4] = S->dx;
            in[5] = S->du;
        }
    }
#endif
    if (rns_call(S, fn, 6, in, 1, res) != 0) {
        LOG_ERR(S, "%s: the model's derivative function failed", fname);
        return RNS_ERROR;
    }
    *out = res[0];
    return RNS_OK;
}

/* ------------------------------------------------------- co-simulation */

RnsStatus rns_do_step(RnsInstance *S, const char *fname, double t0, double H)
{
    double h, tol;
    long n = 1, k;
    if (!(H > 0.0) || !isfinite(H)) {
        /* FMI 2.0 section 4.2.2, FMI 3.0 section 4.2.1: communicationStepSize must be > 0 */
        LOG_ERR(S, "%s: communicationStepSize = %g must be positive and finite", fname, H);
        return RNS_ERROR;
    }
    tol = RNS_TIME_TOL_ABS + RNS_TIME_TOL_REL * fabs(S->d.time);
    if (!isfinite(t0) || fabs(t0 - S->d.time) > tol) {
        LOG_ERR(S, "%s: currentCommunicationPoint = %.17g differs from the FMU time %.17g", fname, t0,
                S->d.time);
        return RNS_ERROR;
    }
    /* The time after the step must be a finite number past t0: t0 + H overflowing to +inf (two steps
     * of 1e308 s) or H below the resolution of t0 (t0 + H == t0) is refused, the state unchanged. */
    if (!isfinite(t0 + H) || !(t0 + H > t0)) {
        LOG_ERR(S, "%s: currentCommunicationPoint %.17g + communicationStepSize %.17g = %.17g is not a "
                   "finite time after %.17g", fname, t0, H, t0 + H, t0);
        return RNS_ERROR;
    }
    /* computing past a defined stopTime is an error (FMI 2.0 section 2.1.6) */
    if (S->d.stop_time_defined && t0 + H > S->d.stop_time + tol + RNS_TIME_TOL_REL * H) {
        LOG_ERR(S, "%s: step to %g goes past stopTime %g", fname, t0 + H, S->d.stop_time);
        return RNS_ERROR;
    }
    if (CFG_SUBSTEP_PARAM >= 0) {
        double hmax = S->d.p[CFG_SUBSTEP_PARAM >= 0 ? CFG_SUBSTEP_PARAM : 0];
        double ratio;
        if (!(hmax > 0.0) || !isfinite(hmax)) {
            LOG_ERR(S, "%s: the substep parameter %s = %g must be positive", fname, CFG_SUBSTEP_NAME, hmax);
            return RNS_ERROR;
        }
        ratio = ceil(H / hmax - 1e-9);
        if (!(ratio <= RNS_MAX_SUBSTEPS)) {
            /* Bounded work per call: refuse before computing anything. Not a
             * usage error: the step is discarded, the state stays at t0. */
            rns_log(S, RNS_DISCARD, RNS_LOG_ERROR,
                    "%s: communicationStepSize %g needs %.0f substeps of %s = %g, more than 1e6 per "
                    "doStep; take smaller communication steps",
                    fname, H, ratio, CFG_SUBSTEP_NAME, hmax);
            S->d.last_successful_time = S->d.time;
            return RNS_DISCARD;
        }
        n = ratio < 1.0 ? 1 : (long)ratio;
    }
    h = H / (double)n;
    if (NX > 0) {
        double *xa = S->x_a, *xb = S->x_b, *tmp;
        memcpy(xa, S->d.x, sizeof(double) * NX);
        for (k = 0; k < n; k++) {
            double tk = t0 + (double)k * h;
            const double *in[5];
            double *out[1];
            in[0] = xa; in[1] = S->d.u; in[2] = S->d.p; in[3] = &tk; in[4] = &h;
            out[0] = xb;
            if (rns_call(S, CFG_FN_STEP, 5, in, 1, out) != 0) {
                LOG_ERR(S, "%s: the model's step function failed at t = %g", fname, tk);
                S->d.state = ST_ERROR;
                return RNS_ERROR;
            }
            if (!all_finite(xb, NX)) {
                LOG_ERR(S, "%s: the model gave a non-finite state (NaN or Inf) in the substep at t = %.17g "
                           "(h = %g); the state is left at t = %.17g", fname, tk, h, t0);
                S->d.state = ST_ERROR;
                return RNS_ERROR;
            }
            tmp = xa; xa = xb; xb = tmp;
        }
        memcpy(S->d.x, xa, sizeof(double) * NX);
    }
    S->d.time = t0 + H;
    S->d.last_successful_time = S->d.time;
    outputs_changed(S); /* outputs are computed when they are read */
    return RNS_OK;
}

/* ------------------------------------------------------- Model Exchange */

/* 1 (logged) when an array argument of the continuous states is not of their number or NULL. */
static int states_array_bad(RnsInstance *S, const char *fname, const void *x, size_t nx, const char *n_what,
                            const char *what)
{
    return rns_size_differs(S, fname, nx, NXC, n_what) || rns_null(S, fname, x, nx, what);
}

RnsStatus rns_set_time(RnsInstance *S, const char *fname, double time)
{
    if (!isfinite(time)) {
        LOG_ERR(S, "%s: time %g is not finite", fname, time);
        return RNS_ERROR;
    }
    if (time < S->d.start_time) {
        LOG_ERR(S, "%s: time %.17g is before the start time %.17g", fname, time, S->d.start_time);
        return RNS_ERROR;
    }
    S->d.time = time;
    outputs_changed(S);
    return RNS_OK;
}

RnsStatus rns_set_continuous_states(RnsInstance *S, const char *fname, const double x[], size_t nx,
                                    const char *n_what, const char *what)
{
    size_t i;
    if (states_array_bad(S, fname, x, nx, n_what, what))
        return RNS_ERROR;
    for (i = 0; i < nx; i++)
        if (!isfinite(x[i])) {
            LOG_ERR(S, "%s: %s[%u] = %g is not finite (nothing set)", fname, what, (unsigned)i, x[i]);
            return RNS_ERROR;
        }
    for (i = 0; i < nx; i++)
        S->d.x[i] = x[i];
    S->d.x_valid = 1; /* the states are the importer's now, not init(p) */
    outputs_changed(S);
    return RNS_OK;
}

RnsStatus rns_get_derivatives(RnsInstance *S, const char *fname, double out[], size_t nx, const char *n_what,
                              const char *what)
{
    size_t i;
    RnsStatus st;
    if (states_array_bad(S, fname, out, nx, n_what, what))
        return RNS_ERROR;
    st = rns_compute_xdot(S, fname);
    if (st != RNS_OK)
        return st;
    for (i = 0; i < nx; i++)
        out[i] = S->xdot[i];
    return RNS_OK;
}

RnsStatus rns_get_continuous_states(RnsInstance *S, const char *fname, double out[], size_t nx, const char *n_what,
                                    const char *what)
{
    size_t i;
    if (states_array_bad(S, fname, out, nx, n_what, what))
        return RNS_ERROR;
    if (rns_ensure_x(S, fname) != RNS_OK)
        return RNS_ERROR;
    for (i = 0; i < nx; i++)
        out[i] = S->d.x[i];
    return RNS_OK;
}

RnsStatus rns_get_nominals(RnsInstance *S, const char *fname, double out[], size_t nx, const char *n_what,
                           const char *what)
{
    size_t i;
    if (states_array_bad(S, fname, out, nx, n_what, what))
        return RNS_ERROR;
    for (i = 0; i < nx; i++)
        out[i] = 1.0; /* angles (rad) and velocities (rad/s) of order one */
    return RNS_OK;
}

/* The discrete states x[NXC ..] become update(x, u, p, t)[NXC ..] (the plants:
 * the torque held for the outputs that use "the torque of the last step"). One
 * pass settles them; no time events. */
RnsStatus rns_update_discrete_states(RnsInstance *S, const char *fname)
{
#if CFG_HAS_ME
    if (NX > NXC) {
        int i;
        if (rns_ensure_x(S, fname) != RNS_OK)
            return RNS_ERROR;
        if (call_xupt(S, CFG_FN_UPDATE, S->d.x, S->x_b) != 0) {
            LOG_ERR(S, "%s: the model's update function failed at t = %g", fname, S->d.time);
            return RNS_ERROR;
        }
        for (i = NXC; i < NX; i++)
            if (!isfinite(S->x_b[i])) {
                LOG_ERR(S, "%s: the model gave a non-finite discrete state at t = %.17g (nothing changed)",
                        fname, S->d.time);
                return RNS_ERROR;
            }
        for (i = NXC; i < NX; i++)
            S->d.x[i] = S->x_b[i];
        outputs_changed(S);
    }
#else
    (void)S;
    (void)fname;
#endif
    return RNS_OK;
}

/* ------------------------------------------------------------- FMU state */

static Snapshot *get_snapshot(RnsInstance *S, const char *fname, void *state)
{
    Snapshot *s = (Snapshot *)state;
    if (s == NULL) {
        LOG_ERR(S, "%s: %s is NULL", fname, S->face->fmu_state);
        return NULL;
    }
    if (s->magic != S->face->state_magic || s->guid_hash != CFG_GUID_HASH) {
        LOG_ERR(S, "%s: %s was not made by this FMU (" CFG_MODEL_IDENTIFIER ")", fname, S->face->fmu_state);
        return NULL;
    }
    if (s->owner != S) {
        LOG_ERR(S, "%s: %s was made by another instance of " CFG_MODEL_IDENTIFIER
                   " (an FMU state belongs to its instance; serialize it to move it)", fname, S->face->fmu_state);
        return NULL;
    }
    return s;
}

/* A new FMU state, owned by S and linked at the head of S's list. */
static Snapshot *new_snapshot(RnsInstance *S, const char *fname)
{
    Snapshot *s = (Snapshot *)S->allocate_memory(1, sizeof(Snapshot));
    if (s == NULL) {
        LOG_ERR(S, "%s: out of memory", fname);
        return NULL;
    }
    memset(s, 0, sizeof *s);
    s->magic = S->face->state_magic;
    s->guid_hash = CFG_GUID_HASH;
    s->owner = S;
    s->prev = NULL;
    s->next = S->states;
    if (S->states != NULL)
        S->states->prev = s;
    S->states = s;
    return s;
}

/* Unlink s from its owner's list and give it back to the importer. */
static void free_snapshot(RnsInstance *S, Snapshot *s)
{
    if (s->prev != NULL)
        s->prev->next = s->next;
    else
        S->states = s->next;
    if (s->next != NULL)
        s->next->prev = s->prev;
    s->magic = 0;
    s->owner = NULL;
    s->prev = s->next = NULL;
    S->free_memory(s);
}

/* Is d a state this FMU can be in? All four times finite, start_time <= time,
 * stop_time >= start_time when defined, flags 0/1, one state-machine state of
 * this instance's interface, x, u, p, y finite, p and u admissible
 * (rns_check_value). The first problem is logged. Used on every FMU state
 * restored or deserialized. */
static int check_data(RnsInstance *S, const char *fname, const ModelData *d)
{
    if (!isfinite(d->time) || !isfinite(d->start_time) || !isfinite(d->stop_time) ||
        !isfinite(d->last_successful_time)) {
        LOG_ERR(S, "%s: FMU state with a non-finite time (time %g, start_time %g, stop_time %g, "
                   "last_successful_time %g)", fname, d->time, d->start_time, d->stop_time,
                d->last_successful_time);
        return 0;
    }
    if (!(d->start_time <= d->time)) {
        LOG_ERR(S, "%s: FMU state with time %.17g before start_time %.17g", fname, d->time, d->start_time);
        return 0;
    }
    if ((d->stop_time_defined != 0 && d->stop_time_defined != 1) || (d->x_valid != 0 && d->x_valid != 1) ||
        (d->y_valid != 0 && d->y_valid != 1)) {
        LOG_ERR(S, "%s: FMU state with a flag not 0/1 (stop_time_defined %d, x_valid %d, y_valid %d)", fname,
                d->stop_time_defined, d->x_valid, d->y_valid);
        return 0;
    }
    if (d->stop_time_defined && !(d->stop_time >= d->start_time)) {
        LOG_ERR(S, "%s: FMU state with stop_time %g before start_time %g", fname, d->stop_time, d->start_time);
        return 0;
    }
    if (d->state <= 0 || !is_one_state((unsigned long)d->state) ||
        !((unsigned int)d->state & (S->face->cs_states | S->face->me_states))) {
        LOG_ERR(S, "%s: FMU state with an invalid state-machine state %d", fname, d->state);
        return 0;
    }
    if (!((unsigned int)d->state & (S->me ? S->face->me_states : S->face->cs_states))) {
        LOG_ERR(S, "%s: FMU state in state %s, which a %s instance cannot be in (a state of the other "
                   "interface)", fname, state_name(S, d->state), S->me ? S->face->me_name : S->face->cs_name);
        return 0;
    }
    if (!all_finite(d->x, NX) || !all_finite(d->u, NU) || !all_finite(d->p, NP) || !all_finite(d->y, NY)) {
        LOG_ERR(S, "%s: FMU state with a non-finite value in x, u, p or y", fname);
        return 0;
    }
    if (!check_values(S, fname, d)) {
        LOG_ERR(S, "%s: FMU state refused (a parameter or input is not admissible)", fname);
        return 0;
    }
    return 1;
}

/* *state == NULL asks for a new copy, otherwise the given one is overwritten
 * (FMI 2.0 section 2.1.8, FMI 3.0 section 2.3.6). */
static Snapshot *target_snapshot(RnsInstance *S, const char *fname, void **state)
{
    Snapshot *s;
    if (*state == NULL) {
        s = new_snapshot(S, fname);
        if (s != NULL)
            *state = s;
        return s;
    }
    return get_snapshot(S, fname, *state);
}

RnsStatus rns_get_fmu_state(RnsInstance *S, const char *fname, void **state)
{
    Snapshot *s;
    if (rns_null(S, fname, state, 1, S->face->fmu_state))
        return RNS_ERROR;
    s = target_snapshot(S, fname, state);
    if (s == NULL)
        return RNS_ERROR;
    s->d = S->d;
    return RNS_OK;
}

RnsStatus rns_set_fmu_state(RnsInstance *S, const char *fname, void *state)
{
    Snapshot *s = get_snapshot(S, fname, state);
    if (s == NULL || !check_data(S, fname, &s->d))
        return RNS_ERROR;
    S->d = s->d;
    S->y_fast_valid = 0;
    return RNS_OK;
}

RnsStatus rns_free_fmu_state(RnsInstance *S, const char *fname, void **state)
{
    Snapshot *s;
    if (state == NULL || *state == NULL)
        return RNS_OK; /* nothing to free */
    s = get_snapshot(S, fname, *state);
    if (s == NULL)
        return RNS_ERROR;
    free_snapshot(S, s);
    *state = NULL;
    return RNS_OK;
}

/*
 * Serialized FMU state: a flat, pointer-free byte image, all numbers
 * little-endian whatever the host (so the check is exact on any platform).
 *
 *   offset  size  content
 *   0       8     magic (face->image_magic: "RNSFMU2S", "RNSFMU3S")
 *   8       4     format version (RNS_SER_VERSION)
 *   12      4     total size of the image in bytes
 *   16      64    GUID (instantiation token) of the FMU, NUL padded
 *   80      16    n_states, n_inputs, n_params, n_outputs (u32 each)
 *   96      32    time, start_time, stop_time, last_successful_time (f64)
 *   128     16    state (face->image_codes), stop_time_defined, x_valid, y_valid (u32)
 *   144     8*(NX+NU+NP+NY)  x, u, p, y (f64)
 *   end-8   8     FNV-1a 64 checksum of all bytes before it
 */
#define RNS_SER_VERSION 1u
#define RNS_SER_GUID_LEN 64
#define RNS_SER_HEADER 144
#define RNS_SER_SIZE (RNS_SER_HEADER + 8 * (NX + NU + NP + NY) + 8)
RNS_STATIC_ASSERT(sizeof(CFG_GUID) < RNS_SER_GUID_LEN, guid_fits);

typedef struct {
    unsigned char *buf;
    size_t pos;
} Writer;

static void put_u32(Writer *w, unsigned long v)
{
    int i;
    for (i = 0; i < 4; i++)
        w->buf[w->pos++] = (unsigned char)((v >> (8 * i)) & 0xffu);
}

static void put_u64(Writer *w, unsigned long long v)
{
    int i;
    for (i = 0; i < 8; i++)
        w->buf[w->pos++] = (unsigned char)((v >> (8 * i)) & 0xffu);
}

/* A double goes through its IEEE 754 bit pattern (same byte order as the
 * 64-bit integers on every platform FMI targets), written little-endian. */
static void put_f64(Writer *w, double v)
{
    unsigned long long bits;
    memcpy(&bits, &v, 8);
    put_u64(w, bits);
}

static unsigned long get_u32(const unsigned char *b)
{
    return (unsigned long)b[0] | ((unsigned long)b[1] << 8) | ((unsigned long)b[2] << 16) |
           ((unsigned long)b[3] << 24);
}

static unsigned long long get_u64(const unsigned char *b)
{
    unsigned long long v = 0;
    int i;
    for (i = 7; i >= 0; i--)
        v = (v << 8) | b[i];
    return v;
}

static double get_f64(const unsigned char *b)
{
    unsigned long long bits = get_u64(b);
    double v;
    memcpy(&v, &bits, 8);
    return v;
}

/* FNV-1a, 64 bit: detects truncation and corruption of an image. */
static unsigned long long fnv1a64(const unsigned char *data, size_t n)
{
    unsigned long long h = 14695981039346656037ull;
    size_t i;
    for (i = 0; i < n; i++) {
        h ^= data[i];
        h *= 1099511628211ull;
    }
    return h;
}

/* The state of an image's code (face->image_codes), 0 if none. */
static int state_of_code(const RnsFace *face, unsigned long code)
{
    int i;
    if (code == 0)
        return 0;
    for (i = 0; i < RNS_N_STATES; i++)
        if (face->image_codes[i] == code)
            return 1 << i;
    return 0;
}

static unsigned long code_of_state(const RnsFace *face, int state)
{
    int i;
    for (i = 0; i < RNS_N_STATES; i++)
        if (state == (1 << i))
            return face->image_codes[i];
    return 0;
}

RnsStatus rns_serialized_size(RnsInstance *S, const char *fname, void *state, size_t *size)
{
    if (rns_null(S, fname, size, 1, "size") || get_snapshot(S, fname, state) == NULL)
        return RNS_ERROR;
    *size = RNS_SER_SIZE;
    return RNS_OK;
}

RnsStatus rns_serialize(RnsInstance *S, const char *fname, void *state, unsigned char *buf, size_t size)
{
    Snapshot *s;
    Writer w;
    const ModelData *d;
    int i;
    if (rns_null(S, fname, buf, 1, "serializedState"))
        return RNS_ERROR;
    s = get_snapshot(S, fname, state);
    if (s == NULL)
        return RNS_ERROR;
    if (size < (size_t)RNS_SER_SIZE) {
        LOG_ERR(S, "%s: buffer of %u bytes, %u needed", fname, (unsigned)size, (unsigned)RNS_SER_SIZE);
        return RNS_ERROR;
    }
    d = &s->d;
    w.buf = buf;
    memcpy(w.buf, S->face->image_magic, 8);
    w.pos = 8;
    put_u32(&w, RNS_SER_VERSION);
    put_u32(&w, (unsigned long)RNS_SER_SIZE);
    memset(w.buf + w.pos, 0, RNS_SER_GUID_LEN);
    memcpy(w.buf + w.pos, CFG_GUID, sizeof(CFG_GUID) - 1);
    w.pos += RNS_SER_GUID_LEN;
    put_u32(&w, NX);
    put_u32(&w, NU);
    put_u32(&w, NP);
    put_u32(&w, NY);
    put_f64(&w, d->time);
    put_f64(&w, d->start_time);
    put_f64(&w, d->stop_time);
    put_f64(&w, d->last_successful_time);
    put_u32(&w, code_of_state(S->face, d->state));
    put_u32(&w, (unsigned long)d->stop_time_defined);
    put_u32(&w, (unsigned long)d->x_valid);
    put_u32(&w, (unsigned long)d->y_valid);
    for (i = 0; i < NX; i++) put_f64(&w, d->x[i]);
    for (i = 0; i < NU; i++) put_f64(&w, d->u[i]);
    for (i = 0; i < NP; i++) put_f64(&w, d->p[i]);
    for (i = 0; i < NY; i++) put_f64(&w, d->y[i]);
    put_u64(&w, fnv1a64(w.buf, w.pos));
    return RNS_OK;
}

RnsStatus rns_deserialize(RnsInstance *S, const char *fname, const unsigned char *b, size_t size, void **state)
{
    char guid[RNS_SER_GUID_LEN + 1];
    ModelData d;
    Snapshot *s;
    size_t pos;
    unsigned long code, flags[3];
    int i;
    if (rns_null(S, fname, b, 1, "serializedState") || rns_null(S, fname, state, 1, S->face->fmu_state))
        return RNS_ERROR;
    if (size < RNS_SER_HEADER) {
        LOG_ERR(S, "%s: image of %u bytes is shorter than the %u-byte header (truncated?)", fname,
                (unsigned)size, (unsigned)RNS_SER_HEADER);
        return RNS_ERROR;
    }
    if (memcmp(b, S->face->image_magic, 8) != 0) {
        LOG_ERR(S, "%s: not a serialized state of %s (bad magic)", fname, S->face->image_kind);
        return RNS_ERROR;
    }
    if (get_u32(b + 8) != RNS_SER_VERSION) {
        LOG_ERR(S, "%s: format version %lu, this FMU reads %u", fname, get_u32(b + 8), RNS_SER_VERSION);
        return RNS_ERROR;
    }
    memcpy(guid, b + 16, RNS_SER_GUID_LEN);
    guid[RNS_SER_GUID_LEN] = '\0';
    if (strcmp(guid, CFG_GUID) != 0) {
        LOG_ERR(S, "%s: the state belongs to the FMU with %s %s, not to this one (%s)", fname, S->face->token,
                guid, CFG_GUID);
        return RNS_ERROR;
    }
    if (get_u32(b + 80) != NX || get_u32(b + 84) != NU || get_u32(b + 88) != NP || get_u32(b + 92) != NY) {
        LOG_ERR(S, "%s: sizes in the image do not match this FMU", fname);
        return RNS_ERROR;
    }
    if (get_u32(b + 12) != (unsigned long)RNS_SER_SIZE || size != (size_t)RNS_SER_SIZE) {
        LOG_ERR(S, "%s: image of %u bytes, %u expected (truncated?)", fname, (unsigned)size,
                (unsigned)RNS_SER_SIZE);
        return RNS_ERROR;
    }
    if (get_u64(b + RNS_SER_SIZE - 8) != fnv1a64(b, RNS_SER_SIZE - 8)) {
        LOG_ERR(S, "%s: checksum mismatch (corrupted image)", fname);
        return RNS_ERROR;
    }
    memset(&d, 0, sizeof d);
    d.time = get_f64(b + 96);
    d.start_time = get_f64(b + 104);
    d.stop_time = get_f64(b + 112);
    d.last_successful_time = get_f64(b + 120);
    code = get_u32(b + 128);
    for (i = 0; i < 3; i++) {
        flags[i] = get_u32(b + 132 + 4 * i);
        if (flags[i] > 1ul) {
            LOG_ERR(S, "%s: flag %lu at offset %d is not 0/1", fname, flags[i], 132 + 4 * i);
            return RNS_ERROR;
        }
    }
    d.stop_time_defined = (int)flags[0];
    d.x_valid = (int)flags[1];
    d.y_valid = (int)flags[2];
    d.state = state_of_code(S->face, code);
    if (d.state == 0) {
        LOG_ERR(S, "%s: invalid state-machine state %lu", fname, code);
        return RNS_ERROR;
    }
    pos = RNS_SER_HEADER;
    for (i = 0; i < NX; i++, pos += 8) d.x[i] = get_f64(b + pos);
    for (i = 0; i < NU; i++, pos += 8) d.u[i] = get_f64(b + pos);
    for (i = 0; i < NP; i++, pos += 8) d.p[i] = get_f64(b + pos);
    for (i = 0; i < NY; i++, pos += 8) d.y[i] = get_f64(b + pos);
    /* every field, before anything is allocated or overwritten */
    if (!check_data(S, fname, &d))
        return RNS_ERROR;
    s = target_snapshot(S, fname, state);
    if (s == NULL)
        return RNS_ERROR;
    s->d = d;
    return RNS_OK;
}
