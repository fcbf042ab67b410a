/*
 * cosimulation.h - the one FMI core of every rnsfmu FMU, under the two faces
 * fmi2Functions.c (FMI 2.0) and fmi3Functions.c (FMI 3.0).
 *
 * The core (cosimulation.c) holds what both FMI versions do alike: the
 * instance and its state machine (the states, the transitions, the check that
 * a call is allowed in the current state), logging, the variable table of
 * model_config.h and the checks of its values, the model's functions (init,
 * step with its substeps, output, derivatives, discrete update, forward
 * derivatives), FMU states (snapshots, their serialized image) and the
 * validation of every state restored. A face translates the API of its FMI
 * version to these calls: its function signatures, value references and
 * types, which call is allowed in which state (the table of its standard),
 * the names and the wording of its standard (RnsFace).
 *
 * The model is data: model_config.h (generated per FMU by rnsfmu.fmu.builder)
 * gives the variable table, the sizes of p, u, y, x, the GUID and its FNV-1a 32
 * hash CFG_GUID_HASH (the per-FMU instance tag), the names of the
 * CasADi-generated entry points and their work-array sizes. It is included
 * here, after <math.h> (its table uses HUGE_VAL). Portable C99: no POSIX
 * calls; the one compiler extension (hidden visibility of the core's symbols
 * under GCC and clang) is guarded.
 *
 * Source FMUs link together: with FMI2_FUNCTION_PREFIX or FMI3_FUNCTION_PREFIX
 * defined (to "<modelIdentifier>_", buildDescription.xml), every external
 * symbol of the core carries that prefix too (RNS_CORE), so that several FMUs'
 * sources compile into one executable. Without it (the shared library of
 * binaries/) the core's names are hidden (-fvisibility=hidden, RNS_INTERNAL):
 * the library exports the fmi2 or fmi3 functions only.
 */
#ifndef RNSFMU_COSIMULATION_H
#define RNSFMU_COSIMULATION_H

#include <math.h>
#include <stddef.h>

/* ------------------------------------------------- the variable table */

/* Where a variable lives: p (parameters), u (inputs) or y (outputs); the
 * Model Exchange derivatives der(x_c[i]) (dx_c/dt, index i) are not rows of
 * model_config.h's table: the core describes them with this kind. */
typedef enum {
    CFG_KIND_PARAMETER = 0,
    CFG_KIND_INPUT = 1,
    CFG_KIND_OUTPUT = 2,
    CFG_KIND_DERIVATIVE = 3
} CfgKind;

/* FMI 2.0 base type of the variable (FMI 3.0: Float64, Int32 or Enumeration,
 * Boolean). All values travel as doubles inside. */
typedef enum {
    CFG_TYPE_REAL = 0,
    CFG_TYPE_INTEGER = 1,
    CFG_TYPE_BOOLEAN = 2
} CfgType;

/* Variability (FMI 2.0 section 2.2.7). Parameters are fixed or tunable,
 * inputs and outputs continuous (Real only) or discrete. */
typedef enum {
    CFG_VAR_FIXED = 0,
    CFG_VAR_TUNABLE = 1,
    CFG_VAR_DISCRETE = 2,
    CFG_VAR_CONTINUOUS = 3
} CfgVariability;

/* One row of the variable table; the FMI 2.0 value reference is the row index. */
typedef struct {
    unsigned int vr;          /* value reference (== row index, checked at start-up) */
    CfgKind kind;             /* p, u or y */
    unsigned int index;       /* index into p, u or y */
    CfgType type;
    CfgVariability variability;
    double start;             /* start value (parameters, inputs); 0 for outputs */
    double min, max;          /* inclusive range; -HUGE_VAL / HUGE_VAL: unbounded;
                                 Boolean: 0, 1. Enforced on parameters and inputs
                                 (set, restored state, end of initialization) */
    const char *name;         /* for log messages */
} CfgVariable;

/* Largest of two sizes, and a size that is valid as a C99 array length. */
#define CFG_MAX(a, b) ((a) > (b) ? (a) : (b))
#define CFG_DIM(n) ((n) > 0 ? (n) : 1)

#include "model_config.h"

#ifndef CFG_HAS_ME
#define CFG_HAS_ME 0
#endif
#ifndef CFG_N_CSTATES
#define CFG_N_CSTATES 0
#endif
#ifndef CFG_N_EVENT_INDICATORS
#define CFG_N_EVENT_INDICATORS 0
#endif
/* the leading outputs the model's output_fast computes (CFG_FN_OUTPUT_FAST); all of them when it has none */
#ifndef CFG_NY_FAST
#define CFG_NY_FAST CFG_N_OUTPUTS
#endif

#define NX CFG_N_STATES
#define NU CFG_N_INPUTS
#define NP CFG_N_PARAMS
#define NY CFG_N_OUTPUTS
#define NV CFG_N_VARS
#define NXC CFG_N_CSTATES
#define NZ CFG_N_EVENT_INDICATORS

/* --------------------------------------------------- external names */

#if defined(FMI3_FUNCTION_PREFIX)
#define RNS_PREFIX FMI3_FUNCTION_PREFIX
#elif defined(FMI2_FUNCTION_PREFIX)
#define RNS_PREFIX FMI2_FUNCTION_PREFIX
#endif
#define RNS_PASTE_(a, b) a##b
#define RNS_PASTE(a, b) RNS_PASTE_(a, b)
#ifdef RNS_PREFIX
#define RNS_CORE(name) RNS_PASTE(RNS_PREFIX, name)
#else
#define RNS_CORE(name) name
#endif
#if defined(__GNUC__) && !defined(_WIN32) && !defined(__CYGWIN__)
#define RNS_INTERNAL __attribute__((visibility("hidden")))
#else
#define RNS_INTERNAL
#endif

#define rns_get_instance RNS_CORE(rns_get_instance)
#define rns_instantiate RNS_CORE(rns_instantiate)
#define rns_free_instance RNS_CORE(rns_free_instance)
#define rns_log RNS_CORE(rns_log)
#define rns_allowed RNS_CORE(rns_allowed)
#define rns_begin RNS_CORE(rns_begin)
#define rns_null RNS_CORE(rns_null)
#define rns_size_differs RNS_CORE(rns_size_differs)
#define rns_set_debug_logging RNS_CORE(rns_set_debug_logging)
#define rns_setup_experiment RNS_CORE(rns_setup_experiment)
#define rns_enter_initialization RNS_CORE(rns_enter_initialization)
#define rns_exit_initialization RNS_CORE(rns_exit_initialization)
#define rns_set_state RNS_CORE(rns_set_state)
#define rns_reset RNS_CORE(rns_reset)
#define rns_row RNS_CORE(rns_row)
#define rns_der_row RNS_CORE(rns_der_row)
#define rns_kind_name RNS_CORE(rns_kind_name)
#define rns_ensure_x RNS_CORE(rns_ensure_x)
#define rns_ensure_y RNS_CORE(rns_ensure_y)
#define rns_output_needs_all RNS_CORE(rns_output_needs_all)
#define rns_compute_xdot RNS_CORE(rns_compute_xdot)
#define rns_check_value RNS_CORE(rns_check_value)
#define rns_fixed_after_init RNS_CORE(rns_fixed_after_init)
#define rns_get_row RNS_CORE(rns_get_row)
#define rns_put_row RNS_CORE(rns_put_row)
#define rns_call RNS_CORE(rns_call)
#define rns_derivative_mode RNS_CORE(rns_derivative_mode)
#define rns_forward RNS_CORE(rns_forward)
#define rns_do_step RNS_CORE(rns_do_step)
#define rns_set_time RNS_CORE(rns_set_time)
#define rns_set_continuous_states RNS_CORE(rns_set_continuous_states)
#define rns_get_derivatives RNS_CORE(rns_get_derivatives)
#define rns_get_continuous_states RNS_CORE(rns_get_continuous_states)
#define rns_get_nominals RNS_CORE(rns_get_nominals)
#define rns_update_discrete_states RNS_CORE(rns_update_discrete_states)
#define rns_get_fmu_state RNS_CORE(rns_get_fmu_state)
#define rns_set_fmu_state RNS_CORE(rns_set_fmu_state)
#define rns_free_fmu_state RNS_CORE(rns_free_fmu_state)
#define rns_serialized_size RNS_CORE(rns_serialized_size)
#define rns_serialize RNS_CORE(rns_serialize)
#define rns_deserialize RNS_CORE(rns_deserialize)

/* ------------------------------------------------------ statuses */

/* The numbers of fmi2Status and fmi3Status (OK, Warning, Discard, Error): a
 * face casts them to its type (checked there). */
typedef enum { RNS_OK = 0, RNS_WARNING = 1, RNS_DISCARD = 2, RNS_ERROR = 3 } RnsStatus;

/* ------------------------------------------------- the state machine */

/* The states of an instance. Co-simulation: instantiated -> initializationMode
 * -> stepComplete (FMI 3.0: StepMode) -> terminated, stepFailed after a
 * discarded doStep (FMI 2.0 only); Model Exchange: instantiated ->
 * initializationMode -> eventMode <-> continuousTimeMode -> terminated; and the
 * error state, entered when the model itself fails. stepCanceled never occurs
 * (doStep is synchronous). Which call is allowed where is the face's table
 * (a mask of these bits per function). */
typedef enum {
    ST_INSTANTIATED = 1 << 0,
    ST_INIT_MODE = 1 << 1,
    ST_STEP_COMPLETE = 1 << 2,
    ST_STEP_FAILED = 1 << 3,
    ST_STEP_CANCELED = 1 << 4,
    ST_TERMINATED = 1 << 5,
    ST_ERROR = 1 << 6,
    ST_EVENT_MODE = 1 << 7,
    ST_CT_MODE = 1 << 8
} RnsState;
#define RNS_N_STATES 9
#define ST_ANY ((1 << RNS_N_STATES) - 1)

/* Log categories, announced in <LogCategories> of modelDescription.xml. */
enum { RNS_LOG_ERROR = 1 << 0, RNS_LOG_WARNING = 1 << 1, RNS_LOG_CALLS = 1 << 2 };

/* ------------------------------------------------------- instance */

/* Everything that makes up the FMU state: plain values, no pointers, so an
 * FMU state copy is a struct assignment. */
typedef struct {
    int state;                 /* RnsState */
    double time;               /* current communication point */
    double start_time, stop_time;
    int stop_time_defined;
    double last_successful_time;
    int x_valid;               /* x == init(p) computed (initialization) */
    int y_valid;               /* y == output(x, u, p, time) */
    double x[CFG_DIM(NX)];
    double u[CFG_DIM(NU)];
    double p[CFG_DIM(NP)];
    double y[CFG_DIM(NY)];
} ModelData;

typedef int (*CasadiFn)(const casadi_real **arg, casadi_real **res, casadi_int *iw,
                        casadi_real *w, int mem);

typedef struct RnsInstance RnsInstance;
typedef struct Snapshot Snapshot;

/* What differs between the FMI versions besides their function signatures. */
typedef struct {
    const char *version;                       /* "FMI 2.0", for messages */
    unsigned int instance_magic;               /* ^ CFG_GUID_HASH: the instance tag */
    unsigned int state_magic;                  /* of an FMU state copy */
    const char *image_magic;                   /* 8 characters: a serialized FMU state */
    const char *image_kind;                    /* "an rnsfmu FMU", for messages */
    const char *state_names[RNS_N_STATES];     /* by bit of RnsState */
    unsigned int image_codes[RNS_N_STATES];    /* a state's number in a serialized image; 0: none */
    unsigned int cs_states, me_states;         /* the states of an instance of each interface */
    const char *section_cs, *section_me;       /* of the state tables, for "not allowed" */
    const char *cs_name, *me_name;             /* "co-simulation", "Model Exchange" */
    const char *int_type;                      /* "fmi2Integer", for messages */
    const char *const *type_names;             /* Real, Integer, Boolean in range messages; NULL: none */
    const char *fmu_state;                     /* "FMUstate", the word of the API */
    const char *token;                         /* "GUID" */
    /* Pass one message to the importer's logger (S->logger, S->env); status: RnsStatus. */
    void (*emit)(const RnsInstance *S, int status, const char *category, const char *message);
} RnsFace;

/* The sizes of the CasADi work arrays (the largest of every function the face calls). */
typedef struct {
    size_t arg, res, iw, w;
} RnsWorkSizes;

#define RNS_NAME_MAX 256
#define RNS_MSG_MAX 1024

typedef void *(*RnsAllocate)(size_t nobj, size_t size);
typedef void (*RnsRelease)(void *obj);
typedef void (*RnsLogger)(void); /* the face's logger type, cast back in RnsFace.emit */

struct RnsInstance {
    unsigned int magic;        /* face->instance_magic ^ CFG_GUID_HASH; first member */
    int me;                    /* 1: a Model Exchange instance, 0: co-simulation */
    ModelData d;
    const RnsFace *face;
    Snapshot *states;          /* FMU states of this instance (doubly linked), or NULL */
    /* importer */
    char name[RNS_NAME_MAX];
    RnsLogger logger;
    void *env;
    RnsAllocate allocate_memory;
    RnsRelease free_memory;
    int logging_on;
    unsigned int log_categories;
    int y_fast_valid;          /* the first CFG_NY_FAST entries of d.y are output_fast's at the current point */
    CfgVariable ders[CFG_DIM(NXC)]; /* der(x_c[i]), kind CFG_KIND_DERIVATIVE */
    /* scratch */
    double x_a[CFG_DIM(NX)], x_b[CFG_DIM(NX)];
    double y_tmp[CFG_DIM(NY)];
    double du[CFG_DIM(NU)], dp[CFG_DIM(NP)], dy[CFG_DIM(NY)];
    double xdot[CFG_DIM(NXC)], dx[CFG_DIM(NX)], xbar[CFG_DIM(NX)], dz[CFG_DIM(NXC + NY)];
    /* CasADi work arrays, sized by the face (RnsWorkSizes), in the same block after the instance */
    const casadi_real **arg;
    casadi_real **res;
    casadi_int *iw;
    casadi_real *w;
    size_t n_arg, n_res;
};

/* --------------------------------------------------------- the API */

/* The instance behind c if it carries this FMU's tag for face, else NULL
 * (nothing can be logged without it). */
RNS_INTERNAL RnsInstance *rns_get_instance(const RnsFace *face, void *c);
/* A new instance in state instantiated, with the start values; NULL if the
 * memory is refused (*why = "out of memory", nothing logged: the face reports
 * it) or the tables of model_config.h are corrupt (logged; *why = NULL). */
RNS_INTERNAL RnsInstance *rns_instantiate(const RnsFace *face, const char *fname, const char *name, int me,
                                          int logging_on, RnsLogger logger, void *env,
                                          RnsAllocate allocate_memory, RnsRelease free_memory,
                                          const RnsWorkSizes *sizes, const char **why);
/* Frees the instance and the FMU states it still holds. */
RNS_INTERNAL void rns_free_instance(RnsInstance *S);

/* Errors and warnings are logged whatever loggingOn says; logCalls when it is on. */
RNS_INTERNAL void rns_log(RnsInstance *S, int status, unsigned int category, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 4, 5)))
#endif
    ;
#define LOG_ERR(S, ...) rns_log((S), RNS_ERROR, RNS_LOG_ERROR, __VA_ARGS__)
#define LOG_CALL(S, ...) rns_log((S), RNS_OK, RNS_LOG_CALLS, __VA_ARGS__)

/* May fname be called in the current state (a mask of RnsState)? Logged if not. */
RNS_INTERNAL int rns_allowed(RnsInstance *S, const char *fname, int mask);
/* The entry of a call: the instance of c (rns_get_instance), the call traced
 * (logCalls), refused (logged; NULL) on an instance of the other interface
 * (want_me 1: Model Exchange only, 0: co-simulation only, -1: either) or in a
 * state not in mask. */
RNS_INTERNAL RnsInstance *rns_begin(const RnsFace *face, void *c, const char *fname, int mask, int want_me);
/* 1 (logged) when an array argument of n elements is NULL. */
RNS_INTERNAL int rns_null(RnsInstance *S, const char *fname, const void *ptr, size_t n, const char *what);
/* 1 (logged) when a size argument is not the one of this FMU. */
RNS_INTERNAL int rns_size_differs(RnsInstance *S, const char *fname, size_t n, size_t want, const char *what);

RNS_INTERNAL RnsStatus rns_set_debug_logging(RnsInstance *S, const char *fname, int logging_on,
                                             size_t n_categories, const char *const categories[]);
RNS_INTERNAL RnsStatus rns_setup_experiment(RnsInstance *S, const char *fname, double start_time,
                                            int stop_time_defined, double stop_time);
RNS_INTERNAL void rns_enter_initialization(RnsInstance *S);
RNS_INTERNAL RnsStatus rns_exit_initialization(RnsInstance *S, const char *fname);
/* A transition without conditions (terminate, enter event / continuous-time mode). */
RNS_INTERNAL void rns_set_state(RnsInstance *S, int state);
/* Back to the state right after instantiation. */
RNS_INTERNAL void rns_reset(RnsInstance *S);

/* Row i of model_config.h's table, or NULL; der(x_c[i]), or NULL. */
RNS_INTERNAL const CfgVariable *rns_row(unsigned long i);
RNS_INTERNAL const CfgVariable *rns_der_row(const RnsInstance *S, unsigned long i);
RNS_INTERNAL const char *rns_kind_name(CfgKind kind);

/* x = init(p) until initialization is over; y = output(x, u, p, t) when stale;
 * S->xdot = deriv(x, u, p, t). A model failure is logged and gives RNS_ERROR. */
RNS_INTERNAL RnsStatus rns_ensure_x(RnsInstance *S, const char *fname);
RNS_INTERNAL RnsStatus rns_ensure_y(RnsInstance *S, const char *fname, int all);
RNS_INTERNAL int rns_output_needs_all(const CfgVariable *v);
RNS_INTERNAL RnsStatus rns_compute_xdot(RnsInstance *S, const char *fname);

/* Is value admissible for row v (finite, integral and in range for Integer,
 * 0/1 for Boolean, within [min, max])? Logged if not. */
RNS_INTERNAL int rns_check_value(RnsInstance *S, const char *fname, const CfgVariable *v, double value);
/* 1 (logged) when v is a fixed parameter and initialization is over; name: the
 * variable's name in the face's API. */
RNS_INTERNAL int rns_fixed_after_init(RnsInstance *S, const char *fname, const CfgVariable *v,
                                      const char *name);
RNS_INTERNAL double rns_get_row(const RnsInstance *S, const CfgVariable *v);
/* Sets parameter or input v (checked before); the outputs become stale. */
RNS_INTERNAL void rns_put_row(RnsInstance *S, const CfgVariable *v, double value);

/* fn(in[0 .. n_in-1]) -> out[0 .. n_out-1] with the instance's work arrays; 0: success. */
RNS_INTERNAL int rns_call(RnsInstance *S, CasadiFn fn, int n_in, const double *const in[], int n_out,
                          double *const out[]);
/* The mode of a partial-derivative call, 1: initialization mode (through x =
 * init(p)), 0: at the current x; -1 (logged) when one of its four arrays
 * (names[i], sizes[i] elements) is NULL. */
RNS_INTERNAL int rns_derivative_mode(RnsInstance *S, const char *fname, const void *const arrays[4],
                                     const size_t sizes[4], const char *const names[4]);
/* The forward derivative of the unknowns for the seeds in S->du, S->dp (and
 * S->dx, Model Exchange after initialization); *out: S->dz = [dx_c/dt; y]
 * (Model Exchange) or S->dy (co-simulation). In initialization mode through
 * x = init(p). */
RNS_INTERNAL RnsStatus rns_forward(RnsInstance *S, const char *fname, int init_mode, const double **out);

/* One communication step from t0 of length H in n = ceil(H / h_max - 1e-9)
 * equal substeps. RNS_ERROR: a usage error (nothing changed) or a model
 * failure (state error); RNS_DISCARD: more than 1e6 substeps, nothing computed,
 * last_successful_time = t0 (the face moves the state machine on). */
RNS_INTERNAL RnsStatus rns_do_step(RnsInstance *S, const char *fname, double t0, double H);

/* Model Exchange; n_what, what: the names of the size and the array argument, for messages. */
RNS_INTERNAL RnsStatus rns_set_time(RnsInstance *S, const char *fname, double time);
RNS_INTERNAL RnsStatus rns_set_continuous_states(RnsInstance *S, const char *fname, const double x[],
                                                 size_t nx, const char *n_what, const char *what);
RNS_INTERNAL RnsStatus rns_get_derivatives(RnsInstance *S, const char *fname, double out[], size_t nx,
                                           const char *n_what, const char *what);
RNS_INTERNAL RnsStatus rns_get_continuous_states(RnsInstance *S, const char *fname, double out[], size_t nx,
                                                 const char *n_what, const char *what);
RNS_INTERNAL RnsStatus rns_get_nominals(RnsInstance *S, const char *fname, double out[], size_t nx,
                                        const char *n_what, const char *what);
/* The discrete states x[NXC ..] become update(x, u, p, t)[NXC ..]. */
RNS_INTERNAL RnsStatus rns_update_discrete_states(RnsInstance *S, const char *fname);

/* FMU states (the face's fmiXGetFMUState ... fmiXDeserializeFMUState). */
RNS_INTERNAL RnsStatus rns_get_fmu_state(RnsInstance *S, const char *fname, void **state);
RNS_INTERNAL RnsStatus rns_set_fmu_state(RnsInstance *S, const char *fname, void *state);
RNS_INTERNAL RnsStatus rns_free_fmu_state(RnsInstance *S, const char *fname, void **state);
RNS_INTERNAL RnsStatus rns_serialized_size(RnsInstance *S, const char *fname, void *state, size_t *size);
RNS_INTERNAL RnsStatus rns_serialize(RnsInstance *S, const char *fname, void *state, unsigned char *buf,
                                     size_t size);
RNS_INTERNAL RnsStatus rns_deserialize(RnsInstance *S, const char *fname, const unsigned char *buf,
                                       size_t size, void **state);

/* Compile-time checks. */
#define RNS_STATIC_ASSERT(cond, name) typedef char rns_assert_##name[(cond) ? 1 : -1]

#endif /* RNSFMU_COSIMULATION_H */
