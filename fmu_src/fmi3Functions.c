/*
 * fmi3Functions.c - the FMI 3.0 face of the rnsfmu FMI core (cosimulation.c):
 * every function of fmi3Functions.h (Co-Simulation, Model Exchange and those of
 * Scheduled Execution, which refuse), translated to the core.
 *
 * The model is the FMI 2.0 FMU's, unchanged: model_config.h and <id>_model.c.
 * model_config3.h adds the FMI 3.0 view (mdesc3.py): value reference 0 is time,
 * the others are scalar rows or 1-D arrays of consecutive rows of
 * model_config.h's table (theta = theta[1..n], ...), with Model Exchange the
 * variables der(<state>) (first = -2), and the reverse-mode functions
 * ader(x, u, p, t, ybar) -> (ubar, pbar), ader0 (x = init(p)) behind
 * fmi3GetAdjointDerivative (with Model Exchange me_ader, me_ader0 of [dx_c/dt; y]).
 *
 * What is FMI 3.0's own and so lives here: the signatures and types of the API
 * (Float64, Int32, Int64 for Enumerations, Boolean; nValues), instantiation
 * without memory callbacks (calloc/free of the C runtime), the variable table of
 * model_config3.h (arrays, time, der()) and its check at instantiation, which call
 * is allowed in which state (FMI 3.0 sections 4.2 and 3.2: Co-Simulation without
 * event mode, hasEventMode = false, no configuration mode; the MASK_ macros), the
 * rules of section 3.2 for what may be set in Continuous-Time Mode, calls of one
 * interface refused on an instance of the other (BEGIN_IF), the adjoint
 * derivatives, the clock and Scheduled Execution functions (refused), and the
 * names of the states and the API in messages (fmi3_face). A discarded doStep
 * (more than 1e6 substeps) leaves the instance in Step Mode with
 * lastSuccessfulTime = t0.
 *
 * With FMI3_FUNCTION_PREFIX defined (buildDescription.xml) the standard
 * fmi3Functions.h renames every fmi3 function, and the core's names carry the
 * same prefix (cosimulation.h).
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "cosimulation.h"

/* ---------------------------------------------- the FMI 3.0 variable table */

/* How FMI 3.0 reads and writes a variable (FMI 3.0 section 2.4.7). */
typedef enum {
    CFG3_FLOAT64 = 0,    /* fmi3Get/SetFloat64 (rows of type Real) */
    CFG3_INT32 = 1,      /* fmi3Get/SetInt32 (Integer) */
    CFG3_BOOLEAN = 2,    /* fmi3Get/SetBoolean (Boolean) */
    CFG3_ENUMERATION = 3 /* fmi3Get/SetInt64 (an Integer option with an EnumerationType) */
} Cfg3Type;

/* An FMI 3.0 variable: a scalar row, or a run of consecutive rows (a 1-D array with <Dimension>),
 * of model_config.h's table; value reference 0 is the independent variable time (first = -1); with
 * Model Exchange the variables der(<state>) (first = -2) follow. */
typedef struct {
    unsigned int vr;     /* FMI 3.0 value reference (== position in CFG3_VARIABLES) */
    int first;           /* first row of CFG_VARIABLES; -1: time; -2: a der() variable (Model Exchange) */
    unsigned int count;  /* number of elements (rows first .. first + count - 1) */
    Cfg3Type type;
    int xc;              /* a continuous state: its first index in x_c; a der() variable: in dx_c/dt;
                            else -1 */
    const char *name;
} Cfg3Variable;

#include "model_config3.h"

#define NV3 CFG3_N_VARS

RNS_STATIC_ASSERT(CFG3_SZ_ARG >= 6, sz3_arg_min);
RNS_STATIC_ASSERT(CFG3_SZ_RES >= 3, sz3_res_min);
RNS_STATIC_ASSERT(CFG3_SZ_ARG >= CFG_SZ_ARG && CFG3_SZ_RES >= CFG_SZ_RES, sz_cover_arg_res);
RNS_STATIC_ASSERT(CFG3_SZ_IW >= CFG_SZ_IW && CFG3_SZ_W >= CFG_SZ_W, sz_cover_iw_w);
RNS_STATIC_ASSERT(fmi3OK == (int)RNS_OK && fmi3Warning == (int)RNS_WARNING &&
                  fmi3Discard == (int)RNS_DISCARD && fmi3Error == (int)RNS_ERROR, fmi3_status_numbers);

static const Cfg3Variable cfg3_vars[NV3] = CFG3_VARIABLES;

/* A row of model_config.h's table (rns_row), by a signed index of Cfg3Variable.first. */
#define ROW(i) rns_row((unsigned long)(i))

/* ------------------------------------------------------ the state machine */

/* FMI 3.0 section 4.2 (co-simulation without event mode): Instantiated ->
 * InitializationMode -> StepMode (the core's ST_STEP_COMPLETE) -> Terminated;
 * section 3.2 (Model Exchange): Instantiated -> InitializationMode -> EventMode
 * <-> ContinuousTimeMode -> Terminated; plus the error state. */
#define ST_STEP_MODE ST_STEP_COMPLETE
#define ST_CS_STATES (ST_INSTANTIATED | ST_INIT_MODE | ST_STEP_MODE | ST_TERMINATED | ST_ERROR)
#define ST_ME_STATES (ST_INSTANTIATED | ST_INIT_MODE | ST_EVENT_MODE | ST_CT_MODE | ST_TERMINATED | ST_ERROR)
#define MASK_SetDebugLogging ST_ANY
#define MASK_EnterInitializationMode ST_INSTANTIATED
#define MASK_ExitInitializationMode ST_INIT_MODE
#define MASK_Terminate (ST_STEP_MODE | ST_EVENT_MODE | ST_CT_MODE)
#define MASK_Reset ST_ANY
#define MASK_Get (ST_INIT_MODE | ST_STEP_MODE | ST_EVENT_MODE | ST_CT_MODE | ST_TERMINATED | ST_ERROR)
#define MASK_Set (ST_INSTANTIATED | ST_INIT_MODE | ST_STEP_MODE | ST_EVENT_MODE | ST_CT_MODE)
#define MASK_FMUState ST_ANY
#define MASK_Derivative (ST_INIT_MODE | ST_STEP_MODE | ST_EVENT_MODE | ST_CT_MODE | ST_TERMINATED)
#define MASK_DoStep ST_STEP_MODE
/* Model Exchange (FMI 3.0 section 3.2) */
#define MASK_EnterEventMode ST_CT_MODE
#define MASK_UpdateDiscreteStates ST_EVENT_MODE
#define MASK_EnterContinuousTimeMode ST_EVENT_MODE
#define MASK_CompletedIntegratorStep ST_CT_MODE
#define MASK_SetTime (ST_EVENT_MODE | ST_CT_MODE)
#define MASK_SetContinuousStates ST_CT_MODE
#define MASK_GetStates (ST_INIT_MODE | ST_EVENT_MODE | ST_CT_MODE | ST_TERMINATED | ST_ERROR)
#define MASK_GetDerivatives MASK_GetStates
#define MASK_GetEventIndicators MASK_GetStates
#define MASK_GetContinuousStates MASK_GetStates
#define MASK_GetNominals ST_ANY
#define MASK_None 0 /* configuration mode, clocks, scheduled execution: never here */

static void emit3(const RnsInstance *S, int status, const char *category, const char *message)
{
    ((fmi3LogMessageCallback)S->logger)(S->env, (fmi3Status)status, category, message);
}

/* The image codes of the states are those of the FMI 3.0 wrapper before the core (Instantiated 1,
 * InitializationMode 2, StepMode 4, Terminated 8, error 16, EventMode 32, ContinuousTimeMode 64). */
static const RnsFace fmi3_face = {
    "FMI 3.0", 0x524e5333u /* "RNS3" */, 0x524e5354u /* "RNST" */, "RNSFMU3S", "an rnsfmu FMI 3.0 FMU",
    {"Instantiated", "InitializationMode", "StepMode", NULL, NULL, "Terminated", "error", "EventMode",
     "ContinuousTimeMode"},
    {1u, 2u, 4u, 0u, 0u, 8u, 16u, 32u, 64u},
    ST_CS_STATES, ST_ME_STATES, "4.2", "4.2", "Co-Simulation", "Model Exchange", "fmi3Int32", NULL,
    "FMUState", "token", emit3};

/* BEGIN, NEED and the functions alike in FMI 2.0: logging, the state machine, FMU states, Model Exchange. */
#define FMI_VERSION 3
#include "fmi_common.h"

#define NOT_SUPPORTED(fname, why)                        \
    do {                                                 \
        LOG_ERR(S, "%s: not supported (%s)", fname, why); \
        return fmi3Error;                                \
    } while (0)

/* -------------------------------------------------------------- variables */

static const char *type3_name(Cfg3Type t)
{
    return t == CFG3_FLOAT64 ? "Float64" : t == CFG3_INT32 ? "Int32" : t == CFG3_BOOLEAN ? "Boolean"
                                                                                      : "Enumeration";
}

/* What the setter/getter of a type is called, for messages. */
static const char *type3_access(Cfg3Type t)
{
    return t == CFG3_ENUMERATION ? "Int64" : type3_name(t);
}

/* The FMI 3.0 variable of vr, of the given access type, or NULL (logged). */
static const Cfg3Variable *lookup(RnsInstance *S, const char *fname, fmi3ValueReference vr, Cfg3Type type)
{
    if (vr >= (fmi3ValueReference)NV3) {
        LOG_ERR(S, "%s: unknown value reference %u", fname, (unsigned)vr);
        return NULL;
    }
    if (cfg3_vars[vr].type != type) {
        LOG_ERR(S, "%s: variable %s (vr %u) is of type %s (fmi3Get/Set%s), not %s", fname, cfg3_vars[vr].name,
                (unsigned)vr, type3_name(cfg3_vars[vr].type), type3_access(cfg3_vars[vr].type),
                type3_name(type));
        return NULL;
    }
    return &cfg3_vars[vr];
}

/* FMI 3.0 section 2.2.6.3 (nValues): the elements of all variables named, in order. */
static int check_count(RnsInstance *S, const char *fname, const fmi3ValueReference vr[], size_t nvr,
                       size_t nValues, const char *what)
{
    size_t i, total = 0;
    for (i = 0; i < nvr; i++)
        total += cfg3_vars[vr[i]].count;
    if (total != nValues) {
        LOG_ERR(S, "%s: the %u variables have %u elements, but %s = %u", fname, (unsigned)nvr,
                (unsigned)total, what, (unsigned)nValues);
        return 0;
    }
    return 1;
}

static int settable(RnsInstance *S, const char *fname, const Cfg3Variable *w)
{
    const CfgVariable *v;
    if (w->first == -1) {
        LOG_ERR(S, "%s: time is the independent variable and cannot be set%s", fname,
                S->me ? " (fmi3SetTime)" : " in co-simulation");
        return 0;
    }
    if (w->first < 0) {
        LOG_ERR(S, "%s: %s is a state derivative and cannot be set", fname, w->name);
        return 0;
    }
    v = ROW(w->first);
    if (v->kind == CFG_KIND_OUTPUT) {
        LOG_ERR(S, "%s: %s is an output and cannot be set", fname, w->name);
        return 0;
    }
    if (rns_fixed_after_init(S, fname, v, w->name))
        return 0;
    if (v->kind == CFG_KIND_PARAMETER && S->d.state == ST_CT_MODE) {
        LOG_ERR(S, "%s: %s is a tunable parameter: set it in Event Mode, not in Continuous-Time Mode (FMI 3.0 "
                   "section 3.2)", fname, w->name);
        return 0;
    }
    return 1;
}

/* Element k of a typed value array, as a double. */
static double elem_in(Cfg3Type type, const void *values, size_t k)
{
    switch (type) {
    case CFG3_FLOAT64: return ((const fmi3Float64 *)values)[k];
    case CFG3_INT32: return (double)((const fmi3Int32 *)values)[k];
    case CFG3_ENUMERATION: return (double)((const fmi3Int64 *)values)[k];
    default: return ((const fmi3Boolean *)values)[k] ? 1.0 : 0.0;
    }
}

/* The getters: check every vr and nValues, compute y (dx_c/dt) once if an output (a derivative) is
 * asked for, then write the elements. */
static fmi3Status get_values(RnsInstance *S, const char *fname, const fmi3ValueReference vr[], size_t nvr,
                             Cfg3Type type, void *values, size_t nValues)
{
    size_t i, k = 0;
    unsigned int j;
    int need_y = 0, need_all = 0, need_xdot = 0;
    for (i = 0; i < nvr; i++) {
        const Cfg3Variable *w = lookup(S, fname, vr[i], type);
        if (w == NULL)
            return fmi3Error;
        need_y |= w->first >= 0 && ROW(w->first)->kind == CFG_KIND_OUTPUT;
        /* an array's rows are consecutive: its last one says whether it reaches past the fast outputs */
        need_all |= w->first >= 0 && w->count > 0 && rns_output_needs_all(ROW(w->first + (int)w->count - 1));
        need_xdot |= w->first == -2;
    }
    if (!check_count(S, fname, vr, nvr, nValues, "nValues"))
        return fmi3Error;
    if (need_y && rns_ensure_y(S, fname, need_all) != RNS_OK)
        return fmi3Error;
    if (need_xdot && rns_compute_xdot(S, fname) != RNS_OK)
        return fmi3Error;
    for (i = 0; i < nvr; i++) {
        const Cfg3Variable *w = &cfg3_vars[vr[i]];
        for (j = 0; j < w->count; j++, k++) {
            double v = w->first == -1 ? S->d.time
                       : w->first == -2 ? S->xdot[w->xc + (int)j]
                                        : rns_get_row(S, ROW(w->first + (int)j));
            switch (type) {
            case CFG3_FLOAT64: ((fmi3Float64 *)values)[k] = v; break;
            case CFG3_INT32: ((fmi3Int32 *)values)[k] = (fmi3Int32)floor(v + 0.5); break;
            case CFG3_ENUMERATION: ((fmi3Int64 *)values)[k] = (fmi3Int64)floor(v + 0.5); break;
            default: ((fmi3Boolean *)values)[k] = v != 0.0 ? fmi3True : fmi3False; break;
            }
        }
    }
    return fmi3OK;
}

/* The setters: every element checked first (type, settable now, value), then
 * applied: a refused call changes nothing. */
static fmi3Status set_values(RnsInstance *S, const char *fname, const fmi3ValueReference vr[], size_t nvr,
                             Cfg3Type type, const void *values, size_t nValues)
{
    size_t i, k = 0;
    unsigned int j;
    for (i = 0; i < nvr; i++) {
        const Cfg3Variable *w = lookup(S, fname, vr[i], type);
        if (w == NULL || !settable(S, fname, w))
            return fmi3Error;
    }
    if (!check_count(S, fname, vr, nvr, nValues, "nValues"))
        return fmi3Error;
    for (i = 0; i < nvr; i++) {
        const Cfg3Variable *w = &cfg3_vars[vr[i]];
        for (j = 0; j < w->count; j++, k++)
            if (!rns_check_value(S, fname, ROW(w->first + (int)j), elem_in(type, values, k)))
                return fmi3Error;
    }
    for (i = 0, k = 0; i < nvr; i++) {
        const Cfg3Variable *w = &cfg3_vars[vr[i]];
        for (j = 0; j < w->count; j++, k++)
            rns_put_row(S, ROW(w->first + (int)j), elem_in(type, values, k));
    }
    return fmi3OK;
}

/* ------------------------------------------------- inquire version, create */

const char *fmi3GetVersion(void) { return fmi3Version; }

static void log_early(fmi3LogMessageCallback logger, fmi3InstanceEnvironment env, const char *fname,
                      const char *why)
{
    char msg[RNS_MSG_MAX];
    if (logger == NULL)
        return;
    snprintf(msg, sizeof msg, "%s: %s", fname, why);
    logger(env, fmi3Error, "logStatusError", msg);
}

/* Is model_config3.h's table consistent with model_config.h's? (logged if not) */
static int table3_ok(RnsInstance *S, const char *fname)
{
    size_t i;
    for (i = 0; i < (size_t)NV3; i++) {
        const Cfg3Variable *w = &cfg3_vars[i];
        int bad = w->vr != i || w->count == 0 ||
                  (w->first == -1 ? (w->count != 1 || w->type != CFG3_FLOAT64)
                   : w->first == -2 ? (w->xc < 0 || w->xc + (long)w->count > (long)NXC)
                   : (w->first < 0 || w->first + (long)w->count > (long)NV ||
                      (w->xc >= 0 && w->xc + (long)w->count > (long)NXC)));
        if (!bad && w->first >= 0) {
            unsigned int j;
            for (j = 1; j < w->count; j++)
                if (ROW(w->first + (int)j)->kind != ROW(w->first)->kind ||
                    ROW(w->first + (int)j)->type != ROW(w->first)->type)
                    bad = 1;
        }
        if (bad) {
            LOG_ERR(S, "%s: corrupt FMI 3.0 variable table (vr %u)", fname, (unsigned)i);
            return 0;
        }
    }
    return 1;
}

/* The checks every instantiation makes (why: a refusal of the caller's own, or NULL), then the instance. */
static RnsInstance *new_instance(const char *fname, fmi3String instanceName, fmi3String instantiationToken,
                                 fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
                                 fmi3LogMessageCallback logMessage, int me, const char *why)
{
    RnsInstance *S;
    RnsWorkSizes sizes;
    if (instanceName == NULL || instanceName[0] == '\0')
        why = "instanceName is NULL or empty";
    else if (instantiationToken == NULL || strcmp(instantiationToken, CFG_GUID) != 0)
        why = "the instantiationToken does not match the one of this binary (" CFG_GUID ")";
    if (why != NULL) {
        log_early(logMessage, instanceEnvironment, fname, why);
        return NULL;
    }
    sizes.arg = CFG3_SZ_ARG;
    sizes.res = CFG3_SZ_RES;
    sizes.iw = CFG3_SZ_IW;
    sizes.w = CFG3_SZ_W;
    S = rns_instantiate(&fmi3_face, fname, instanceName, me, loggingOn, (RnsLogger)logMessage,
                        instanceEnvironment, calloc, free, &sizes, &why);
    if (S == NULL) {
        if (why != NULL)
            log_early(logMessage, instanceEnvironment, fname, why);
        return NULL;
    }
    if (!table3_ok(S, fname)) {
        rns_free_instance(S);
        return NULL;
    }
    return S;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible,
                                         fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate)
{
    const char *why = NULL;
    (void)resourcePath;       /* no resources */
    (void)visible;            /* no user interface */
    (void)earlyReturnAllowed; /* doStep never returns early */
    (void)intermediateUpdate; /* providesIntermediateUpdate = false */
    (void)requiredIntermediateVariables;
    if (eventModeUsed)
        why = "eventModeUsed = true, but this FMU has no event mode in co-simulation (hasEventMode = false)";
    else if (nRequiredIntermediateVariables > 0)
        why = "requiredIntermediateVariables given, but this FMU provides no intermediate update";
    return new_instance("fmi3InstantiateCoSimulation", instanceName, instantiationToken, loggingOn,
                        instanceEnvironment, logMessage, 0, why);
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible,
                                          fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage)
{
    (void)resourcePath; (void)visible;
#if CFG_HAS_ME
    return new_instance("fmi3InstantiateModelExchange", instanceName, instantiationToken, loggingOn,
                        instanceEnvironment, logMessage, 1, NULL);
#else
    (void)instanceName; (void)instantiationToken; (void)loggingOn;
    log_early(logMessage, instanceEnvironment, "fmi3InstantiateModelExchange",
              "this FMI 3.0 FMU implements Co-Simulation only");
    return NULL;
#endif
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible,
                                               fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage,
                                               fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption)
{
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    log_early(logMessage, instanceEnvironment, "fmi3InstantiateScheduledExecution",
              "this FMI 3.0 FMU implements Co-Simulation only");
    return NULL;
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    BEGIN("fmi3EnterInitializationMode", MASK_EnterInitializationMode);
    (void)toleranceDefined; /* fixed-step substeps: no tolerance to honour */
    (void)tolerance;
    if (rns_setup_experiment(S, "fmi3EnterInitializationMode", startTime, stopTimeDefined, stopTime) != RNS_OK)
        return fmi3Error;
    rns_enter_initialization(S);
    return fmi3OK;
}

/* ------------------------------------------------------- getters, setters */

#define GETTER(T, CT, TYPE3)                                                                        \
    fmi3Status fmi3Get##T(fmi3Instance instance, const fmi3ValueReference valueReferences[],       \
                          size_t nValueReferences, CT values[], size_t nValues)                     \
    {                                                                                               \
        BEGIN("fmi3Get" #T, MASK_Get);                                                              \
        NEED(valueReferences, nValueReferences, "fmi3Get" #T, "valueReferences");                   \
        NEED(values, nValues, "fmi3Get" #T, "values");                                              \
        return get_values(S, "fmi3Get" #T, valueReferences, nValueReferences, TYPE3, values,        \
                          nValues);                                                                 \
    }
#define SETTER(T, CT, TYPE3)                                                                        \
    fmi3Status fmi3Set##T(fmi3Instance instance, const fmi3ValueReference valueReferences[],       \
                          size_t nValueReferences, const CT values[], size_t nValues)               \
    {                                                                                               \
        BEGIN("fmi3Set" #T, MASK_Set);                                                              \
        NEED(valueReferences, nValueReferences, "fmi3Set" #T, "valueReferences");                   \
        NEED(values, nValues, "fmi3Set" #T, "values");                                              \
        return set_values(S, "fmi3Set" #T, valueReferences, nValueReferences, TYPE3, values,        \
                          nValues);                                                                 \
    }
/* The types this FMU has no variable of: any value reference is refused. */
#define NO_GETTER(T, CT)                                                                            \
    fmi3Status fmi3Get##T(fmi3Instance instance, const fmi3ValueReference valueReferences[],       \
                          size_t nValueReferences, CT values[], size_t nValues)                     \
    {                                                                                               \
        BEGIN("fmi3Get" #T, MASK_Get);                                                              \
        (void)valueReferences; (void)values; (void)nValues;                                         \
        if (nValueReferences > 0) {                                                                 \
            LOG_ERR(S, "fmi3Get" #T ": this FMU has no " #T " variables");                          \
            return fmi3Error;                                                                       \
        }                                                                                           \
        return fmi3OK;                                                                              \
    }
#define NO_SETTER(T, CT)                                                                            \
    fmi3Status fmi3Set##T(fmi3Instance instance, const fmi3ValueReference valueReferences[],       \
                          size_t nValueReferences, const CT values[], size_t nValues)               \
    {                                                                                               \
        BEGIN("fmi3Set" #T, MASK_Set);                                                              \
        (void)valueReferences; (void)values; (void)nValues;                                         \
        if (nValueReferences > 0) {                                                                 \
            LOG_ERR(S, "fmi3Set" #T ": this FMU has no " #T " variables");                          \
            return fmi3Error;                                                                       \
        }                                                                                           \
        return fmi3OK;                                                                              \
    }

GETTER(Float64, fmi3Float64, CFG3_FLOAT64)
GETTER(Int32, fmi3Int32, CFG3_INT32)
GETTER(Int64, fmi3Int64, CFG3_ENUMERATION)
GETTER(Boolean, fmi3Boolean, CFG3_BOOLEAN)
SETTER(Float64, fmi3Float64, CFG3_FLOAT64)
SETTER(Int32, fmi3Int32, CFG3_INT32)
SETTER(Int64, fmi3Int64, CFG3_ENUMERATION)
SETTER(Boolean, fmi3Boolean, CFG3_BOOLEAN)
NO_GETTER(Float32, fmi3Float32)
NO_GETTER(Int8, fmi3Int8)
NO_GETTER(UInt8, fmi3UInt8)
NO_GETTER(Int16, fmi3Int16)
NO_GETTER(UInt16, fmi3UInt16)
NO_GETTER(UInt32, fmi3UInt32)
NO_GETTER(UInt64, fmi3UInt64)
NO_GETTER(String, fmi3String)
NO_SETTER(Float32, fmi3Float32)
NO_SETTER(Int8, fmi3Int8)
NO_SETTER(UInt8, fmi3UInt8)
NO_SETTER(Int16, fmi3Int16)
NO_SETTER(UInt16, fmi3UInt16)
NO_SETTER(UInt32, fmi3UInt32)
NO_SETTER(UInt64, fmi3UInt64)
NO_SETTER(String, fmi3String)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, size_t valueSizes[], fmi3Binary values[],
                         size_t nValues)
{
    BEGIN("fmi3GetBinary", MASK_Get);
    (void)valueReferences; (void)valueSizes; (void)values; (void)nValues;
    if (nValueReferences > 0) {
        LOG_ERR(S, "fmi3GetBinary: this FMU has no Binary variables");
        return fmi3Error;
    }
    return fmi3OK;
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, const size_t valueSizes[], const fmi3Binary values[],
                         size_t nValues)
{
    BEGIN("fmi3SetBinary", MASK_Set);
    (void)valueReferences; (void)valueSizes; (void)values; (void)nValues;
    if (nValueReferences > 0) {
        LOG_ERR(S, "fmi3SetBinary: this FMU has no Binary variables");
        return fmi3Error;
    }
    return fmi3OK;
}

/* --------------------------------------------------- clocks, events: none */

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Clock values[])
{
    BEGIN("fmi3GetClock", ST_ANY);
    (void)valueReferences; (void)nValueReferences; (void)values;
    NOT_SUPPORTED("fmi3GetClock", "this FMU has no clocks");
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, const fmi3Clock values[])
{
    BEGIN("fmi3SetClock", ST_ANY);
    (void)valueReferences; (void)nValueReferences; (void)values;
    NOT_SUPPORTED("fmi3SetClock", "this FMU has no clocks");
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                               size_t *nDependencies)
{
    BEGIN("fmi3GetNumberOfVariableDependencies", ST_ANY);
    (void)valueReference; (void)nDependencies;
    NOT_SUPPORTED("fmi3GetNumberOfVariableDependencies",
                  "providesPerElementDependencies = false; see <ModelStructure>");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[],
                                       fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[], size_t nDependencies)
{
    BEGIN("fmi3GetVariableDependencies", ST_ANY);
    (void)dependent; (void)elementIndicesOfDependent; (void)independents;
    (void)elementIndicesOfIndependents; (void)dependencyKinds; (void)nDependencies;
    NOT_SUPPORTED("fmi3GetVariableDependencies",
                  "providesPerElementDependencies = false; see <ModelStructure>");
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance)
{
    BEGIN("fmi3EnterConfigurationMode", ST_ANY);
    NOT_SUPPORTED("fmi3EnterConfigurationMode", "this FMU has no structural parameters");
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance)
{
    BEGIN("fmi3ExitConfigurationMode", ST_ANY);
    NOT_SUPPORTED("fmi3ExitConfigurationMode", "this FMU has no structural parameters");
}

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[],
                                  fmi3IntervalQualifier qualifiers[])
{
    BEGIN("fmi3GetIntervalDecimal", ST_ANY);
    (void)valueReferences; (void)nValueReferences; (void)intervals; (void)qualifiers;
    NOT_SUPPORTED("fmi3GetIntervalDecimal", "this FMU has no clocks");
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[],
                                   fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[])
{
    BEGIN("fmi3GetIntervalFraction", ST_ANY);
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions; (void)qualifiers;
    NOT_SUPPORTED("fmi3GetIntervalFraction", "this FMU has no clocks");
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Float64 shifts[])
{
    BEGIN("fmi3GetShiftDecimal", ST_ANY);
    (void)valueReferences; (void)nValueReferences; (void)shifts;
    NOT_SUPPORTED("fmi3GetShiftDecimal", "this FMU has no clocks");
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[])
{
    BEGIN("fmi3GetShiftFraction", ST_ANY);
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    NOT_SUPPORTED("fmi3GetShiftFraction", "this FMU has no clocks");
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, const fmi3Float64 intervals[])
{
    BEGIN("fmi3SetIntervalDecimal", ST_ANY);
    (void)valueReferences; (void)nValueReferences; (void)intervals;
    NOT_SUPPORTED("fmi3SetIntervalDecimal", "this FMU has no clocks");
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[])
{
    BEGIN("fmi3SetIntervalFraction", ST_ANY);
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    NOT_SUPPORTED("fmi3SetIntervalFraction", "this FMU has no clocks");
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Float64 shifts[])
{
    BEGIN("fmi3SetShiftDecimal", ST_ANY);
    (void)valueReferences; (void)nValueReferences; (void)shifts;
    NOT_SUPPORTED("fmi3SetShiftDecimal", "this FMU has no clocks");
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3UInt64 counters[],
                                const fmi3UInt64 resolutions[])
{
    BEGIN("fmi3SetShiftFraction", ST_ANY);
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    NOT_SUPPORTED("fmi3SetShiftFraction", "this FMU has no clocks");
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance)
{
    BEGIN("fmi3EvaluateDiscreteStates", ST_ANY);
    NOT_SUPPORTED("fmi3EvaluateDiscreteStates", "providesEvaluateDiscreteStates = false");
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime)
{
    BEGIN("fmi3ActivateModelPartition", ST_ANY);
    (void)clockReference; (void)activationTime;
    NOT_SUPPORTED("fmi3ActivateModelPartition", "Scheduled Execution is not implemented");
}

/* ------------------------------------------------------- Model Exchange */

/* Event Mode: the discrete states x[NXC ..] become update(x, u, p, t)[NXC ..]. One pass settles them:
 * discreteStatesNeedUpdate is false; no time events, no state events. */
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime)
{
    const char *fname = "fmi3UpdateDiscreteStates";
    BEGIN_ME("fmi3UpdateDiscreteStates", MASK_UpdateDiscreteStates);
    NEED(discreteStatesNeedUpdate, 1, fname, "discreteStatesNeedUpdate");
    NEED(terminateSimulation, 1, fname, "terminateSimulation");
    NEED(nominalsOfContinuousStatesChanged, 1, fname, "nominalsOfContinuousStatesChanged");
    NEED(valuesOfContinuousStatesChanged, 1, fname, "valuesOfContinuousStatesChanged");
    NEED(nextEventTimeDefined, 1, fname, "nextEventTimeDefined");
    NEED(nextEventTime, 1, fname, "nextEventTime");
    if (rns_update_discrete_states(S, fname) != RNS_OK)
        return fmi3Error;
    *discreteStatesNeedUpdate = fmi3False;
    *terminateSimulation = fmi3False;
    *nominalsOfContinuousStatesChanged = fmi3False;
    *valuesOfContinuousStatesChanged = fmi3False;
    *nextEventTimeDefined = fmi3False;
    *nextEventTime = 0.0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators)
{
    BEGIN_ME("fmi3GetNumberOfEventIndicators", ST_ANY);
    NEED(nEventIndicators, 1, "fmi3GetNumberOfEventIndicators", "nEventIndicators");
    *nEventIndicators = NZ;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates)
{
    BEGIN_ME("fmi3GetNumberOfContinuousStates", ST_ANY);
    NEED(nContinuousStates, 1, "fmi3GetNumberOfContinuousStates", "nContinuousStates");
    *nContinuousStates = NXC;
    return fmi3OK;
}

/* ------------------------------------------------------- partial derivatives */

/* FMI 3.0 section 3.2.6 (fmi3GetDirectionalDerivative, fmi3GetAdjointDerivative), Float64 only; seed and
 * sensitivity hold the elements of the variables named, in order.
 * Co-Simulation: unknowns are outputs, knowns inputs; in Initialization Mode (InitialUnknowns) also the
 * parameters (initial = "exact"), the derivative then going through x0 = init(p).
 * Model Exchange: unknowns are outputs and state derivatives der(...), knowns inputs and continuous states
 * (after initialization) or inputs and parameters (Initialization Mode, through x = init(p)); the
 * functions are those of [dx_c/dt; y] (CFG_FN_ME_DDER/_DDER0 forward, CFG3_FN_ME_ADER/_ADER0 reverse). */

/* Where element j of unknown variable w lives in dz = [dx_c/dt; y] (ME) or dy (CS). */
static int unknown_slot(const RnsInstance *S, const Cfg3Variable *w, unsigned int j)
{
    if (w->first == -2)
        return w->xc + (int)j;
    return (S->me ? NXC : 0) + (int)ROW(w->first + (int)j)->index;
}

static int check_unknowns(RnsInstance *S, const char *fname, const fmi3ValueReference unknowns[],
                          size_t nUnknowns)
{
    size_t i;
    for (i = 0; i < nUnknowns; i++) {
        fmi3ValueReference vr = unknowns[i];
        const Cfg3Variable *w = vr < (fmi3ValueReference)NV3 ? &cfg3_vars[vr] : NULL;
        int ok = w != NULL && w->type == CFG3_FLOAT64 &&
                 ((w->first >= 0 && ROW(w->first)->kind == CFG_KIND_OUTPUT) || (S->me && w->first == -2));
        if (!ok) {
            LOG_ERR(S, "%s: unknowns[%u] = %u is not a Float64 output%s", fname, (unsigned)i, (unsigned)vr,
                    S->me ? " or state derivative" : "");
            return 0;
        }
    }
    return 1;
}

/* 0: input, 1: parameter (initialization mode), 2: continuous state (ME, after initialization) */
static int known_kind(const RnsInstance *S, const Cfg3Variable *w, int init_mode)
{
    if (w->first < 0 || w->type != CFG3_FLOAT64)
        return -1;
    if (ROW(w->first)->kind == CFG_KIND_INPUT)
        return 0;
    if (init_mode && ROW(w->first)->kind == CFG_KIND_PARAMETER)
        return 1;
    if (S->me && !init_mode && w->xc >= 0)
        return 2;
    return -1;
}

static int check_knowns(RnsInstance *S, const char *fname, const fmi3ValueReference knowns[], size_t nKnowns,
                        int init_mode)
{
    size_t i;
    for (i = 0; i < nKnowns; i++) {
        fmi3ValueReference vr = knowns[i];
        const Cfg3Variable *w = vr < (fmi3ValueReference)NV3 ? &cfg3_vars[vr] : NULL;
        if (w == NULL || known_kind(S, w, init_mode) < 0) {
            LOG_ERR(S, "%s: knowns[%u] = %u is not a Float64 input%s", fname, (unsigned)i, (unsigned)vr,
                    init_mode ? " or parameter" : S->me ? " or continuous state" : "");
            return 0;
        }
    }
    return 1;
}


/* The seeds of the knowns (forward mode) into S->du, S->dp, S->dx. */
static fmi3Status seed_knowns(RnsInstance *S, const char *fname, const fmi3ValueReference knowns[], size_t nKnowns,
                              const fmi3Float64 seed[], int init_mode)
{
    size_t i, k;
    unsigned int j;
    memset(S->du, 0, sizeof S->du);
    memset(S->dp, 0, sizeof S->dp);
    memset(S->dx, 0, sizeof S->dx);
    for (i = 0, k = 0; i < nKnowns; i++) {
        const Cfg3Variable *w = &cfg3_vars[knowns[i]];
        int kind = known_kind(S, w, init_mode);
        for (j = 0; j < w->count; j++, k++) {
            const CfgVariable *v = ROW(w->first + (int)j);
            if (!isfinite(seed[k])) {
                LOG_ERR(S, "%s: seed[%u] is not finite", fname, (unsigned)k);
                return fmi3Error;
            }
            if (kind == 0)
                S->du[v->index] += seed[k];
            else if (kind == 1)
                S->dp[v->index] += seed[k];
            else
                S->dx[w->xc + (int)j] += seed[k];
        }
    }
    return fmi3OK;
}

static const char *const derivative_args[4] = {"unknowns", "knowns", "seed", "sensitivity"};

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                        size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns,
                                        const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[],
                                        size_t nSensitivity)
{
    const char *fname = "fmi3GetDirectionalDerivative";
    int init_mode;
    size_t i, k;
    unsigned int j;
    const double *out;
    BEGIN("fmi3GetDirectionalDerivative", MASK_Derivative);
    init_mode = rns_derivative_mode(S, fname, (const void *const[4]){unknowns, knowns, seed, sensitivity},
                                    (const size_t[4]){nUnknowns, nKnowns, nSeed, nSensitivity}, derivative_args);
    if (init_mode < 0 || !check_unknowns(S, fname, unknowns, nUnknowns) ||
        !check_knowns(S, fname, knowns, nKnowns, init_mode))
        return fmi3Error;
    if (!check_count(S, fname, knowns, nKnowns, nSeed, "nSeed") ||
        !check_count(S, fname, unknowns, nUnknowns, nSensitivity, "nSensitivity"))
        return fmi3Error;
    if (seed_knowns(S, fname, knowns, nKnowns, seed, init_mode) != fmi3OK)
        return fmi3Error;
    if (nUnknowns == 0)
        return fmi3OK;
    if (rns_forward(S, fname, init_mode, &out) != RNS_OK)
        return fmi3Error;
    for (i = 0, k = 0; i < nUnknowns; i++) {
        const Cfg3Variable *w = &cfg3_vars[unknowns[i]];
        for (j = 0; j < w->count; j++, k++) {
            double v = out[unknown_slot(S, w, j)];
            if (!isfinite(v)) {
                LOG_ERR(S, "%s: non-finite derivative of %s", fname, w->name);
                return fmi3Error;
            }
            sensitivity[k] = v;
        }
    }
    return fmi3OK;
}

/* sensitivity = (d unknowns / d knowns)^T seed: seed has the unknowns' elements, sensitivity the
 * knowns' (CasADi reverse mode). */
fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                    size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns,
                                    const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[],
                                    size_t nSensitivity)
{
    const char *fname = "fmi3GetAdjointDerivative";
    int init_mode, rc;
    size_t i, k;
    unsigned int j;
    double *bar;
    const double *in[5];
    double *res[3];
    CasadiFn fn;
    BEGIN("fmi3GetAdjointDerivative", MASK_Derivative);
    init_mode = rns_derivative_mode(S, fname, (const void *const[4]){unknowns, knowns, seed, sensitivity},
                                    (const size_t[4]){nUnknowns, nKnowns, nSeed, nSensitivity}, derivative_args);
    if (init_mode < 0 || !check_unknowns(S, fname, unknowns, nUnknowns) ||
        !check_knowns(S, fname, knowns, nKnowns, init_mode))
        return fmi3Error;
    if (!check_count(S, fname, unknowns, nUnknowns, nSeed, "nSeed") ||
        !check_count(S, fname, knowns, nKnowns, nSensitivity, "nSensitivity"))
        return fmi3Error;
    bar = S->me ? S->dz : S->dy;
    memset(S->dz, 0, sizeof S->dz);
    memset(S->dy, 0, sizeof S->dy);
    for (i = 0, k = 0; i < nUnknowns; i++) {
        const Cfg3Variable *w = &cfg3_vars[unknowns[i]];
        for (j = 0; j < w->count; j++, k++) {
            if (!isfinite(seed[k])) {
                LOG_ERR(S, "%s: seed[%u] is not finite", fname, (unsigned)k);
                return fmi3Error;
            }
            bar[unknown_slot(S, w, j)] += seed[k];
        }
    }
    if (nKnowns == 0)
        return fmi3OK;
    if (!init_mode && rns_ensure_x(S, fname) != RNS_OK)
        return fmi3Error;
    memset(S->xbar, 0, sizeof S->xbar);
    in[0] = S->d.x; in[1] = S->d.u; in[2] = S->d.p; in[3] = &S->d.time; in[4] = bar;
    res[0] = S->du; res[1] = S->dp; res[2] = NULL;
    fn = init_mode ? CFG3_FN_ADER0 : CFG3_FN_ADER;
#if CFG_HAS_ME
    if (S->me && init_mode) {
        fn = CFG3_FN_ME_ADER0;
    } else if (S->me) { /* (x, u, p, t, zbar) -> (xbar, ubar, pbar) */
        fn = CFG3_FN_ME_ADER;
        res[0] = S->xbar; res[1] = S->du; res[2] = S->dp;
    }
#endif
    rc = rns_call(S, fn, 5, in, 3, res);
    if (rc != 0) {
        LOG_ERR(S, "%s: the model's adjoint function failed", fname);
        return fmi3Error;
    }
    for (i = 0, k = 0; i < nKnowns; i++) {
        const Cfg3Variable *w = &cfg3_vars[knowns[i]];
        int kind = known_kind(S, w, init_mode);
        for (j = 0; j < w->count; j++, k++) {
            const CfgVariable *v = ROW(w->first + (int)j);
            double val = kind == 0 ? S->du[v->index] : kind == 1 ? S->dp[v->index] : S->xbar[w->xc + (int)j];
            if (!isfinite(val)) {
                LOG_ERR(S, "%s: non-finite adjoint for %s", fname, v->name);
                return fmi3Error;
            }
            sensitivity[k] = val;
        }
    }
    return fmi3OK;
}

/* ----------------------------------------------------------- co-simulation */

fmi3Status fmi3EnterStepMode(fmi3Instance instance)
{
    BEGIN_CS("fmi3EnterStepMode", MASK_None); /* only from event mode, which this FMU has not */
    return fmi3Error;
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues)
{
    BEGIN_CS("fmi3GetOutputDerivatives", MASK_Get);
    (void)valueReferences; (void)nValueReferences; (void)orders; (void)values; (void)nValues;
    NOT_SUPPORTED("fmi3GetOutputDerivatives", "maxOutputDerivativeOrder = 0");
}


fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime)
{
    const char *fname = "fmi3DoStep";
    RnsStatus st;
    BEGIN_CS("fmi3DoStep", MASK_DoStep);
    (void)noSetFMUStatePriorToCurrentPoint;
    NEED(eventHandlingNeeded, 1, fname, "eventHandlingNeeded");
    NEED(terminateSimulation, 1, fname, "terminateSimulation");
    NEED(earlyReturn, 1, fname, "earlyReturn");
    NEED(lastSuccessfulTime, 1, fname, "lastSuccessfulTime");
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    *lastSuccessfulTime = S->d.time;
    /* a discarded step (more than 1e6 substeps): nothing computed, the FMU stays at t0 in Step Mode */
    st = rns_do_step(S, fname, currentCommunicationPoint, communicationStepSize);
    *lastSuccessfulTime = S->d.time; /* t0 unless the step was taken */
    return (fmi3Status)st;
}
