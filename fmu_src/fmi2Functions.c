/*
 * fmi2Functions.c - the FMI 2.0 face of the rnsfmu FMI core (cosimulation.c):
 * every function of fmi2Functions.h, co-simulation and Model Exchange,
 * translated to the core.
 *
 * What is FMI 2.0's own and so lives here: the signatures and types of the
 * API, the memory callbacks and logger of fmi2Instantiate, the value
 * references (the rows of model_config.h's table; with Model Exchange the
 * variables der(state i) at CFG_N_VARS + i), which call is allowed in which
 * state (the tables of FMI 2.0 sections 4.2.4 and 3.2.3: the MASK_ macros), the
 * rules of section 3.2.3 for what may be set in continuousTimeMode, the status
 * functions, stepFailed after a discarded doStep (section 4.2.3: the master may
 * then get values and status, set an FMU state back, reset or terminate), and
 * the names of the states and of the API in messages (fmi2_face).
 *
 * With FMI2_FUNCTION_PREFIX defined (to "<modelIdentifier>_", FMI 2.0 section
 * 2.1.1; sources/buildDescription.xml says so), the standard fmi2Functions.h
 * renames every fmi2 function to <modelIdentifier>_fmi2..., and the core's
 * names carry the same prefix (cosimulation.h), so several FMUs' sources
 * compile into one executable.
 */
#include <string.h>

#include "fmi2Functions.h"
#include "cosimulation.h"

RNS_STATIC_ASSERT(fmi2OK == (int)RNS_OK && fmi2Warning == (int)RNS_WARNING &&
                  fmi2Discard == (int)RNS_DISCARD && fmi2Error == (int)RNS_ERROR, fmi2_status_numbers);

/* The states of each interface (section 4.2.4; section 3.2.3 for Model Exchange). */
#define ST_CS_STATES (ST_INSTANTIATED | ST_INIT_MODE | ST_STEP_COMPLETE | ST_STEP_FAILED | \
                      ST_STEP_CANCELED | ST_TERMINATED | ST_ERROR)
#define ST_ME_STATES (ST_INSTANTIATED | ST_INIT_MODE | ST_EVENT_MODE | ST_CT_MODE | ST_TERMINATED | \
                      ST_ERROR)
/* Which calls are allowed where (FMI 2.0 table in section 4.2.4). */
#define MASK_SetDebugLogging ST_ANY
#define MASK_SetupExperiment ST_INSTANTIATED
#define MASK_EnterInitializationMode ST_INSTANTIATED
#define MASK_ExitInitializationMode ST_INIT_MODE
#define MASK_Terminate (ST_STEP_COMPLETE | ST_STEP_FAILED | ST_STEP_CANCELED | ST_EVENT_MODE | ST_CT_MODE)
#define MASK_Reset ST_ANY
#define MASK_Get (ST_INIT_MODE | ST_STEP_COMPLETE | ST_STEP_FAILED | ST_STEP_CANCELED | \
                  ST_TERMINATED | ST_ERROR | ST_EVENT_MODE | ST_CT_MODE)
#define MASK_Set (ST_INSTANTIATED | ST_INIT_MODE | ST_STEP_COMPLETE | ST_EVENT_MODE | ST_CT_MODE)
#define MASK_FMUState ST_ANY
#define MASK_DirectionalDerivative MASK_Get
#define MASK_InputDerivatives (ST_INSTANTIATED | ST_INIT_MODE | ST_STEP_COMPLETE)
#define MASK_OutputDerivatives (ST_STEP_COMPLETE | ST_STEP_FAILED | ST_STEP_CANCELED | \
                                ST_TERMINATED | ST_ERROR)
#define MASK_DoStep ST_STEP_COMPLETE
#define MASK_CancelStep 0 /* only in stepInProgress, which never occurs */
#define MASK_GetStatus (ST_STEP_COMPLETE | ST_STEP_FAILED | ST_STEP_CANCELED | ST_TERMINATED)
/* Model Exchange (FMI 2.0 table in section 3.2.3) */
#define MASK_SetTime (ST_EVENT_MODE | ST_CT_MODE)
#define MASK_SetContinuousStates ST_CT_MODE
#define MASK_GetDerivatives (ST_INIT_MODE | ST_EVENT_MODE | ST_CT_MODE | ST_TERMINATED | ST_ERROR)
#define MASK_GetEventIndicators MASK_GetDerivatives
#define MASK_GetContinuousStates MASK_GetDerivatives
#define MASK_GetNominals (ST_INSTANTIATED | MASK_GetDerivatives)
#define MASK_EnterEventMode (ST_EVENT_MODE | ST_CT_MODE)
#define MASK_NewDiscreteStates ST_EVENT_MODE
#define MASK_EnterContinuousTimeMode ST_EVENT_MODE
#define MASK_CompletedIntegratorStep ST_CT_MODE

static void emit2(const RnsInstance *S, int status, const char *category, const char *message)
{
    /* The message is a printf format for the logger: pass ours as an argument. */
    ((fmi2CallbackLogger)S->logger)(S->env, S->name, (fmi2Status)status, category, "%s", message);
}

static const char *const type_names2[] = {"Real", "Integer", "Boolean"};

static const RnsFace fmi2_face = {
    "FMI 2.0", 0x524e5331u /* "RNS1" */, 0x524e5353u /* "RNSS" */, "RNSFMU2S", "an rnsfmu FMU",
    {"instantiated", "initializationMode", "stepComplete", "stepFailed", "stepCanceled", "terminated",
     "error", "eventMode", "continuousTimeMode"},
    {1u << 0, 1u << 1, 1u << 2, 1u << 3, 1u << 4, 1u << 5, 1u << 6, 1u << 7, 1u << 8},
    ST_CS_STATES, ST_ME_STATES, "4.2.4", "3.2.3", "co-simulation", "Model Exchange", "fmi2Integer",
    type_names2, "FMUstate", "GUID", emit2};

/* BEGIN, NEED and the functions alike in FMI 3.0: logging, the state machine, FMU states, Model Exchange. */
#define FMI_VERSION 2
#include "fmi_common.h"

#if NXC > 0
static const unsigned int cfg_state_vrs[NXC] = CFG_STATE_VRS;
#endif

/* -------------------------------------------------------------- variables */

static const char *type_name(CfgType type)
{
    return type_names2[type];
}

/* The variable of value reference vr: a row of the table, or der(state i) at NV + i. */
static const CfgVariable *var_at(const RnsInstance *S, fmi2ValueReference vr)
{
    const CfgVariable *v = rns_row(vr);
    return v != NULL ? v : vr >= (fmi2ValueReference)NV ? rns_der_row(S, vr - (fmi2ValueReference)NV) : NULL;
}

static const CfgVariable *lookup(RnsInstance *S, const char *fname, fmi2ValueReference vr, CfgType type)
{
    const CfgVariable *v = var_at(S, vr);
    if (v == NULL) {
        LOG_ERR(S, "%s: unknown value reference %u", fname, (unsigned)vr);
        return NULL;
    }
    if (v->type != type) {
        LOG_ERR(S, "%s: variable %s (vr %u) is of type %s, not %s", fname, v->name, (unsigned)vr,
                type_name(v->type), type_name(type));
        return NULL;
    }
    return v;
}

/* May v be set now? FMI 2.0 section 4.2.4, footnotes of the state table:
 * instantiated: variables with initial exact/approx (parameters) and inputs;
 * initializationMode: the same; stepComplete: tunable parameters and inputs. */
static int settable(RnsInstance *S, const char *fname, const CfgVariable *v)
{
    if (v->kind == CFG_KIND_OUTPUT || v->kind == CFG_KIND_DERIVATIVE) {
        LOG_ERR(S, "%s: %s is an %s and cannot be set%s", fname, v->name,
                v->kind == CFG_KIND_OUTPUT ? "output" : "state derivative",
                S->me ? " (continuous states: fmi2SetContinuousStates)" : "");
        return 0;
    }
    /* FMI 2.0 section 3.2.3: in continuousTimeMode only continuous inputs;
     * tunable parameters and discrete inputs in eventMode. */
    if (S->d.state == ST_CT_MODE && !(v->kind == CFG_KIND_INPUT && v->variability == CFG_VAR_CONTINUOUS)) {
        LOG_ERR(S, "%s: %s %s cannot be set in continuousTimeMode (only continuous inputs; "
                   "enter eventMode first)", fname, rns_kind_name(v->kind), v->name);
        return 0;
    }
    return !rns_fixed_after_init(S, fname, v, v->name);
}

/* Check every vr; compute y (and dx_c/dt) once if an output (a derivative) is asked for. */
static fmi2Status prepare_get(RnsInstance *S, const char *fname, const fmi2ValueReference vr[], size_t nvr,
                              CfgType type)
{
    size_t i;
    int need_y = 0, need_all = 0, need_xdot = 0;
    RnsStatus st;
    for (i = 0; i < nvr; i++) {
        const CfgVariable *v = lookup(S, fname, vr[i], type);
        if (v == NULL)
            return fmi2Error;
        need_y |= v->kind == CFG_KIND_OUTPUT;
        need_all |= rns_output_needs_all(v);
        need_xdot |= v->kind == CFG_KIND_DERIVATIVE;
    }
    st = need_y ? rns_ensure_y(S, fname, need_all) : RNS_OK;
    if (st == RNS_OK && need_xdot)
        st = rns_compute_xdot(S, fname);
    return (fmi2Status)st;
}

/* Element i of the one non-NULL value array of a setter, as a double. */
static double set_value_at(size_t i, const double *values_real, const fmi2Integer *values_int,
                           const fmi2Boolean *values_bool)
{
    return values_real != NULL  ? values_real[i]
           : values_int != NULL ? (double)values_int[i]
                                : (values_bool[i] ? 1.0 : 0.0);
}

/* Check every element first (type, settable now, value), then apply: a refused call changes nothing. */
static fmi2Status set_values(RnsInstance *S, const char *fname, const fmi2ValueReference vr[], size_t nvr,
                             CfgType type, const double *values_real, const fmi2Integer *values_int,
                             const fmi2Boolean *values_bool)
{
    size_t i;
    for (i = 0; i < nvr; i++) {
        const CfgVariable *v = lookup(S, fname, vr[i], type);
        if (v == NULL || !settable(S, fname, v) ||
            !rns_check_value(S, fname, v, set_value_at(i, values_real, values_int, values_bool)))
            return fmi2Error;
    }
    for (i = 0; i < nvr; i++)
        rns_put_row(S, rns_row(vr[i]), set_value_at(i, values_real, values_int, values_bool));
    return fmi2OK;
}

/* ------------------------------------------------ inquire platform, create */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }


fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    RnsInstance *S;
    RnsWorkSizes sizes;
    const char *why = NULL;
    (void)fmuResourceLocation; /* no resources */
    (void)visible;             /* no user interface */
    if (functions == NULL)
        return NULL; /* no way to report anything */
    if (functions->allocateMemory == NULL || functions->freeMemory == NULL)
        why = "the allocateMemory and freeMemory callbacks are required";
    else if (instanceName == NULL || instanceName[0] == '\0')
        why = "instanceName is NULL or empty (FMI 2.0 section 2.1.5)";
    else if (fmuType != fmi2CoSimulation && !(CFG_HAS_ME && fmuType == fmi2ModelExchange))
        why = CFG_HAS_ME ? "fmuType must be fmi2CoSimulation or fmi2ModelExchange"
                         : "this FMU implements co-simulation only (fmuType must be fmi2CoSimulation)";
    else if (fmuGUID == NULL || strcmp(fmuGUID, CFG_GUID) != 0)
        why = "the GUID does not match the one of this binary (" CFG_GUID ")";
    if (why == NULL) {
        sizes.arg = CFG_SZ_ARG;
        sizes.res = CFG_SZ_RES;
        sizes.iw = CFG_SZ_IW;
        sizes.w = CFG_SZ_W;
        S = rns_instantiate(&fmi2_face, "fmi2Instantiate", instanceName, fmuType == fmi2ModelExchange,
                            loggingOn, (RnsLogger)functions->logger, functions->componentEnvironment,
                            functions->allocateMemory, functions->freeMemory, &sizes, &why);
        if (S != NULL || why == NULL)
            return S;
    }
    /* errors are reported whatever loggingOn says (see the core's log_enabled) */
    if (functions->logger != NULL)
        functions->logger(functions->componentEnvironment, instanceName != NULL ? instanceName : "?",
                          fmi2Error, "logStatusError", "fmi2Instantiate: %s", why);
    return NULL;
}

fmi2Status fmi2SetupExperiment(fmi2Component instance, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    BEGIN("fmi2SetupExperiment", MASK_SetupExperiment);
    (void)toleranceDefined; /* fixed-step substeps: no tolerance to honour */
    (void)tolerance;
    return (fmi2Status)rns_setup_experiment(S, "fmi2SetupExperiment", startTime, stopTimeDefined, stopTime);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component instance)
{
    BEGIN("fmi2EnterInitializationMode", MASK_EnterInitializationMode);
    rns_enter_initialization(S);
    return fmi2OK;
}

/* ------------------------------------------------------- getters, setters */

fmi2Status fmi2GetReal(fmi2Component instance, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    size_t i;
    fmi2Status st;
    BEGIN("fmi2GetReal", MASK_Get);
    NEED(vr, nvr, "fmi2GetReal", "vr");
    NEED(value, nvr, "fmi2GetReal", "value");
    st = prepare_get(S, "fmi2GetReal", vr, nvr, CFG_TYPE_REAL);
    for (i = 0; st == fmi2OK && i < nvr; i++)
        value[i] = rns_get_row(S, var_at(S, vr[i]));
    return st;
}

fmi2Status fmi2GetInteger(fmi2Component instance, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    size_t i;
    fmi2Status st;
    BEGIN("fmi2GetInteger", MASK_Get);
    NEED(vr, nvr, "fmi2GetInteger", "vr");
    NEED(value, nvr, "fmi2GetInteger", "value");
    st = prepare_get(S, "fmi2GetInteger", vr, nvr, CFG_TYPE_INTEGER);
    for (i = 0; st == fmi2OK && i < nvr; i++) {
        double v = floor(rns_get_row(S, var_at(S, vr[i])) + 0.5);
        if (!(v >= -2147483648.0 && v <= 2147483647.0)) {
            LOG_ERR(S, "fmi2GetInteger: %s = %g does not fit an fmi2Integer", var_at(S, vr[i])->name, v);
            return fmi2Error;
        }
        value[i] = (fmi2Integer)v;
    }
    return st;
}

fmi2Status fmi2GetBoolean(fmi2Component instance, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    size_t i;
    fmi2Status st;
    BEGIN("fmi2GetBoolean", MASK_Get);
    NEED(vr, nvr, "fmi2GetBoolean", "vr");
    NEED(value, nvr, "fmi2GetBoolean", "value");
    st = prepare_get(S, "fmi2GetBoolean", vr, nvr, CFG_TYPE_BOOLEAN);
    for (i = 0; st == fmi2OK && i < nvr; i++)
        value[i] = rns_get_row(S, var_at(S, vr[i])) != 0.0 ? fmi2True : fmi2False;
    return st;
}

fmi2Status fmi2GetString(fmi2Component instance, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    BEGIN("fmi2GetString", MASK_Get);
    (void)vr;
    (void)value;
    if (nvr > 0) {
        LOG_ERR(S, "fmi2GetString: this FMU has no String variables");
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component instance, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    BEGIN("fmi2SetReal", MASK_Set);
    NEED(vr, nvr, "fmi2SetReal", "vr");
    NEED(value, nvr, "fmi2SetReal", "value");
    return set_values(S, "fmi2SetReal", vr, nvr, CFG_TYPE_REAL, value, NULL, NULL);
}

fmi2Status fmi2SetInteger(fmi2Component instance, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[])
{
    BEGIN("fmi2SetInteger", MASK_Set);
    NEED(vr, nvr, "fmi2SetInteger", "vr");
    NEED(value, nvr, "fmi2SetInteger", "value");
    return set_values(S, "fmi2SetInteger", vr, nvr, CFG_TYPE_INTEGER, NULL, value, NULL);
}

fmi2Status fmi2SetBoolean(fmi2Component instance, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[])
{
    BEGIN("fmi2SetBoolean", MASK_Set);
    NEED(vr, nvr, "fmi2SetBoolean", "vr");
    NEED(value, nvr, "fmi2SetBoolean", "value");
    return set_values(S, "fmi2SetBoolean", vr, nvr, CFG_TYPE_BOOLEAN, NULL, NULL, value);
}

fmi2Status fmi2SetString(fmi2Component instance, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    BEGIN("fmi2SetString", MASK_Set);
    (void)vr;
    (void)value;
    if (nvr > 0) {
        LOG_ERR(S, "fmi2SetString: this FMU has no String variables");
        return fmi2Error;
    }
    return fmi2OK;
}

/* ------------------------------------------------- directional derivative */

/* The index in x_c of the state variable of value reference vr, or -1. */
static int state_index(fmi2ValueReference vr)
{
#if NXC > 0
    int i;
    for (i = 0; i < NXC; i++)
        if (cfg_state_vrs[i] == vr)
            return i;
#else
    (void)vr;
#endif
    return -1;
}

/* FMI 2.0 section 2.1.9. Co-simulation: the unknowns are outputs, the knowns
 * inputs; in initialization mode (section 2.2.8, InitialUnknowns) also the
 * variables with initial = "exact", here the parameters, the derivative then
 * going through x0 = init(p). Model Exchange: the unknowns are outputs and
 * state derivatives; the knowns are inputs and continuous states (eventMode,
 * continuousTimeMode, ...) or inputs and parameters (initializationMode). */
static const char *const derivative_args[4] = {"vUnknown_ref", "dvUnknown", "vKnown_ref", "dvKnown"};

fmi2Status fmi2GetDirectionalDerivative(fmi2Component instance, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    const char *fname = "fmi2GetDirectionalDerivative";
    const double *out;
    int init_mode;
    size_t i;
    BEGIN("fmi2GetDirectionalDerivative", MASK_DirectionalDerivative);
    init_mode = rns_derivative_mode(S, fname, (const void *const[4]){vUnknown_ref, dvUnknown, vKnown_ref, dvKnown},
                                    (const size_t[4]){nUnknown, nUnknown, nKnown, nKnown}, derivative_args);
    if (init_mode < 0)
        return fmi2Error;
    for (i = 0; i < nUnknown; i++) {
        const CfgVariable *v = var_at(S, vUnknown_ref[i]);
        if (v == NULL || v->type != CFG_TYPE_REAL ||
            !(v->kind == CFG_KIND_OUTPUT || (S->me && v->kind == CFG_KIND_DERIVATIVE))) {
            LOG_ERR(S, "%s: vUnknown_ref[%u] = %u is not a Real output%s", fname, (unsigned)i,
                    (unsigned)vUnknown_ref[i], S->me ? " or state derivative" : "");
            return fmi2Error;
        }
    }
    memset(S->du, 0, sizeof S->du);
    memset(S->dp, 0, sizeof S->dp);
    memset(S->dx, 0, sizeof S->dx);
    for (i = 0; i < nKnown; i++) {
        const CfgVariable *v = var_at(S, vKnown_ref[i]);
        int xi = S->me && !init_mode ? state_index(vKnown_ref[i]) : -1;
        if (v == NULL || v->type != CFG_TYPE_REAL ||
            !(v->kind == CFG_KIND_INPUT || xi >= 0 || (init_mode && v->kind == CFG_KIND_PARAMETER))) {
            LOG_ERR(S, "%s: vKnown_ref[%u] = %u is not a Real input%s", fname, (unsigned)i,
                    (unsigned)vKnown_ref[i],
                    S->me ? (init_mode ? " or parameter (initializationMode)" : " or continuous state")
                          : (init_mode ? " or parameter" : ""));
            return fmi2Error;
        }
        if (!isfinite(dvKnown[i])) {
            LOG_ERR(S, "%s: dvKnown[%u] is not finite", fname, (unsigned)i);
            return fmi2Error;
        }
        if (v->kind == CFG_KIND_INPUT)
            S->du[v->index] += dvKnown[i];
        else if (v->kind == CFG_KIND_PARAMETER)
            S->dp[v->index] += dvKnown[i];
        else
            S->dx[xi] += dvKnown[i];
    }
    if (nUnknown == 0)
        return fmi2OK;
    if (rns_forward(S, fname, init_mode, &out) != RNS_OK)
        return fmi2Error;
    for (i = 0; i < nUnknown; i++) {
        const CfgVariable *v = var_at(S, vUnknown_ref[i]);
        double d = out[v->kind == CFG_KIND_DERIVATIVE ? (int)v->index : (S->me ? NXC : 0) + (int)v->index];
        if (!isfinite(d)) {
            LOG_ERR(S, "%s: non-finite derivative of %s", fname, v->name);
            return fmi2Error;
        }
        dvUnknown[i] = d;
    }
    return fmi2OK;
}

/* ----------------------------------------------------- co-simulation only */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component instance, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    BEGIN("fmi2SetRealInputDerivatives", MASK_InputDerivatives);
    (void)vr; (void)nvr; (void)order; (void)value;
    /* canInterpolateInputs = false in modelDescription.xml */
    LOG_ERR(S, "fmi2SetRealInputDerivatives: not supported (canInterpolateInputs = false)");
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component instance, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    BEGIN("fmi2GetRealOutputDerivatives", MASK_OutputDerivatives);
    (void)vr; (void)nvr; (void)order; (void)value;
    /* maxOutputDerivativeOrder = 0 in modelDescription.xml */
    LOG_ERR(S, "fmi2GetRealOutputDerivatives: not supported (maxOutputDerivativeOrder = 0)");
    return fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component instance, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    RnsStatus st;
    BEGIN("fmi2DoStep", MASK_DoStep);
    (void)noSetFMUStatePriorToCurrentPoint; /* states are cheap copies; nothing to drop */
    st = rns_do_step(S, "fmi2DoStep", currentCommunicationPoint, communicationStepSize);
    /* a discarded step (more than 1e6 substeps): the instance is in stepFailed
     * (FMI 2.0 section 4.2.3), fmi2LastSuccessfulTime = t0 */
    if (st == RNS_DISCARD)
        rns_set_state(S, ST_STEP_FAILED);
    return (fmi2Status)st;
}

fmi2Status fmi2CancelStep(fmi2Component instance)
{
    BEGIN("fmi2CancelStep", MASK_CancelStep);
    return fmi2Error; /* not reached: MASK_CancelStep is empty */
}

fmi2Status fmi2GetStatus(fmi2Component instance, const fmi2StatusKind s, fmi2Status *value)
{
    BEGIN("fmi2GetStatus", MASK_GetStatus);
    NEED(value, 1, "fmi2GetStatus", "value");
    /* fmi2DoStepStatus/fmi2PendingStatus only make sense after fmi2Pending,
     * which this FMU never returns (FMI 2.0 section 4.2.3): fmi2Discard. */
    LOG_ERR(S, "fmi2GetStatus: status kind %d not available (doStep is never pending)", (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component instance, const fmi2StatusKind s, fmi2Real *value)
{
    BEGIN("fmi2GetRealStatus", MASK_GetStatus);
    NEED(value, 1, "fmi2GetRealStatus", "value");
    if (s == fmi2LastSuccessfulTime) {
        *value = S->d.last_successful_time;
        return fmi2OK;
    }
    LOG_ERR(S, "fmi2GetRealStatus: status kind %d not available", (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component instance, const fmi2StatusKind s, fmi2Integer *value)
{
    BEGIN("fmi2GetIntegerStatus", MASK_GetStatus);
    NEED(value, 1, "fmi2GetIntegerStatus", "value");
    LOG_ERR(S, "fmi2GetIntegerStatus: status kind %d not available", (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component instance, const fmi2StatusKind s, fmi2Boolean *value)
{
    BEGIN("fmi2GetBooleanStatus", MASK_GetStatus);
    NEED(value, 1, "fmi2GetBooleanStatus", "value");
    if (s == fmi2Terminated) {
        *value = fmi2False; /* the slave never asks to end the simulation */
        return fmi2OK;
    }
    LOG_ERR(S, "fmi2GetBooleanStatus: status kind %d not available", (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component instance, const fmi2StatusKind s, fmi2String *value)
{
    BEGIN("fmi2GetStringStatus", MASK_GetStatus);
    NEED(value, 1, "fmi2GetStringStatus", "value");
    LOG_ERR(S, "fmi2GetStringStatus: status kind %d not available", (int)s);
    return fmi2Discard;
}

/* ------------------------------------------------------- Model Exchange */

/* One pass settles the discrete states: newDiscreteStatesNeeded is always false; no time events. */
fmi2Status fmi2NewDiscreteStates(fmi2Component instance, fmi2EventInfo *eventInfo)
{
    BEGIN_ME("fmi2NewDiscreteStates", MASK_NewDiscreteStates);
    NEED(eventInfo, 1, "fmi2NewDiscreteStates", "eventInfo");
    if (rns_update_discrete_states(S, "fmi2NewDiscreteStates") != RNS_OK)
        return fmi2Error;
    eventInfo->newDiscreteStatesNeeded = fmi2False;
    eventInfo->terminateSimulation = fmi2False;
    eventInfo->nominalsOfContinuousStatesChanged = fmi2False;
    eventInfo->valuesOfContinuousStatesChanged = fmi2False;
    eventInfo->nextEventTimeDefined = fmi2False;
    eventInfo->nextEventTime = 0.0;
    return fmi2OK;
}

