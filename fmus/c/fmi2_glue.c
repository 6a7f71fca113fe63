/* FMI 2.0 Co-Simulation + Model Exchange glue over the shared core (unity build). */
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "fmu_core.c"

typedef struct {
    fmi2CallbackFunctions callbacks;
} Fmi2Glue;

typedef struct {
    Instance core;
    Fmi2Glue glue;
} Fmi2Instance;

static void fmi2_forward_log(void *instance, int status, const char *category, const char *message)
{
    Fmi2Instance *c = (Fmi2Instance *)instance;
    if (c->glue.callbacks.logger != NULL) {
        c->glue.callbacks.logger(c->glue.callbacks.componentEnvironment, c->core.instance_name,
                                 (fmi2Status)status, category, message);
    }
}

#define CORE(c) (&((Fmi2Instance *)(c))->core)
#define CHECK_INSTANCE(c)                                                                                      \
    do {                                                                                                       \
        if ((c) == NULL) return fmi2Error;                                                                     \
    } while (0)

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    CHECK_INSTANCE(c);
    return (fmi2Status)core_set_debug_logging(CORE(c), loggingOn, nCategories, categories);
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    Fmi2Instance *c;
    char problem[300];
    (void)fmuResourceLocation;
    (void)visible;
    if (functions == NULL || instanceName == NULL) {
        return NULL;
    }
    if (fmuGUID == NULL || strcmp(fmuGUID, INSTANTIATION_TOKEN) != 0) {
        if (functions->logger != NULL) {
            functions->logger(functions->componentEnvironment, instanceName, fmi2Error, "logStatusError",
                              "fmi2Instantiate: wrong GUID (expected " INSTANTIATION_TOKEN ")");
        }
        return NULL;
    }
#if !HAS_MODEL_EXCHANGE
    if (fmuType == fmi2ModelExchange) {
        if (functions->logger != NULL) {
            functions->logger(functions->componentEnvironment, instanceName, fmi2Error, "logStatusError",
                              "fmi2Instantiate: this FMU supports Co-Simulation only");
        }
        return NULL;
    }
#endif
    if (core_build_problem(problem, sizeof problem) != NULL) {
        if (functions->logger != NULL) {
            /* formatted here, without '%': importers treat the message itself as a printf format */
            char message[400];
            size_t n;
            snprintf(message, sizeof message, "fmi2Instantiate: the FMU refuses to start: %s", problem);
            for (n = 0; message[n] != '\0'; n++) {
                if (message[n] == '%') message[n] = '#';
            }
            functions->logger(functions->componentEnvironment, instanceName, fmi2Error, "logStatusError", message);
        }
        return NULL;
    }
    c = (Fmi2Instance *)calloc(1, sizeof *c);
    if (c == NULL) {
        return NULL;
    }
    core_init(&c->core, instanceName, fmuType == fmi2CoSimulation, loggingOn);
    c->glue.callbacks = *functions;
    c->core.log_function = fmi2_forward_log;
    return c;
}

void fmi2FreeInstance(fmi2Component c)
{
    if (c != NULL) {
        core_free_all_states(CORE(c)); /* FMU states the importer did not free */
    }
    free(c);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    Instance *core;
    CHECK_INSTANCE(c);
    core = CORE(c);
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    if (!core_mode_ok(core, BIT(MODE_INSTANTIATED), "fmi2SetupExperiment")) {
        return fmi2Error;
    }
    if (!isfinite(startTime)) {
        return (fmi2Status)core_error(core, "fmi2SetupExperiment: startTime = %g is not finite", startTime);
    }
    core->s.start_time = startTime;
    core->s.r[VR_TIME] = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    CHECK_INSTANCE(c);
    return (fmi2Status)core_enter_initialization(CORE(c), CORE(c)->s.start_time);
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    CHECK_INSTANCE(c);
    return (fmi2Status)core_exit_initialization(CORE(c));
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    CHECK_INSTANCE(c);
    return (fmi2Status)core_terminate(CORE(c));
}

fmi2Status fmi2Reset(fmi2Component c)
{
    CHECK_INSTANCE(c);
    return (fmi2Status)core_reset(CORE(c));
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    CHECK_INSTANCE(c);
    return (fmi2Status)core_get_real(CORE(c), vr, nvr, value);
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    CHECK_INSTANCE(c);
    return (fmi2Status)core_get_int(CORE(c), vr, nvr, value);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    CHECK_INSTANCE(c);
    (void)vr;
    (void)value;
    return (fmi2Status)core_no_variables(CORE(c), nvr, "fmi2GetBoolean");
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    CHECK_INSTANCE(c);
    (void)vr;
    (void)value;
    return (fmi2Status)core_no_variables(CORE(c), nvr, "fmi2GetString");
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    CHECK_INSTANCE(c);
    return (fmi2Status)core_set_real(CORE(c), vr, nvr, value);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    CHECK_INSTANCE(c);
    return (fmi2Status)core_set_int(CORE(c), vr, nvr, value);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])
{
    CHECK_INSTANCE(c);
    (void)vr;
    (void)value;
    return (fmi2Status)core_no_variables(CORE(c), nvr, "fmi2SetBoolean");
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    CHECK_INSTANCE(c);
    (void)vr;
    (void)value;
    return (fmi2Status)core_no_variables(CORE(c), nvr, "fmi2SetString");
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    CHECK_INSTANCE(c);
    return (fmi2Status)core_get_state(CORE(c), FMUstate);
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    CHECK_INSTANCE(c);
    return (fmi2Status)core_set_state(CORE(c), FMUstate);
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    CHECK_INSTANCE(c);
    return (fmi2Status)core_free_state(CORE(c), FMUstate);
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    CHECK_INSTANCE(c);
    (void)FMUstate;
    if (size == NULL) {
        return (fmi2Status)core_error(CORE(c), "fmi2SerializedFMUstateSize: NULL size pointer");
    }
    *size = core_serialized_size();
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size)
{
    CHECK_INSTANCE(c);
    return (fmi2Status)core_serialize(CORE(c), FMUstate, (unsigned char *)serializedState, size);
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    CHECK_INSTANCE(c);
    return (fmi2Status)core_deserialize(CORE(c), (const unsigned char *)serializedState, size, FMUstate);
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    CHECK_INSTANCE(c);
    return (fmi2Status)core_directional(CORE(c), vUnknown_ref, nUnknown, vKnown_ref, nKnown, dvKnown, dvUnknown);
}

/* ---------------------------- Model Exchange ----------------------------- */

fmi2Status fmi2EnterEventMode(fmi2Component c)
{
    CHECK_INSTANCE(c);
    if (!core_mode_ok(CORE(c), BIT(MODE_CONTINUOUS) | BIT(MODE_EVENT), "fmi2EnterEventMode")) {
        return fmi2Error;
    }
    CORE(c)->s.mode = MODE_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info)
{
    int x_changed = 0;
    Status status;
    CHECK_INSTANCE(c);
    if (info == NULL) {
        return (fmi2Status)core_error(CORE(c), "fmi2NewDiscreteStates: NULL eventInfo");
    }
    status = core_update_discrete(CORE(c), &x_changed, "fmi2NewDiscreteStates");
    info->newDiscreteStatesNeeded = fmi2False; /* the whole event iteration ran in this call */
    info->terminateSimulation = fmi2False;
    info->nominalsOfContinuousStatesChanged = fmi2False;
    info->valuesOfContinuousStatesChanged = x_changed ? fmi2True : fmi2False;
    info->nextEventTimeDefined = fmi2False;
    info->nextEventTime = 0.0;
    return (fmi2Status)status;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c)
{
    CHECK_INSTANCE(c);
    if (!core_mode_ok(CORE(c), BIT(MODE_EVENT), "fmi2EnterContinuousTimeMode")) {
        return fmi2Error;
    }
    CORE(c)->s.mode = MODE_CONTINUOUS;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation)
{
    int enter = 0;
    Status status;
    CHECK_INSTANCE(c);
    (void)noSetFMUStatePriorToCurrentPoint;
    if (enterEventMode == NULL || terminateSimulation == NULL) {
        return (fmi2Status)core_error(CORE(c), "fmi2CompletedIntegratorStep: NULL output pointer");
    }
    status = core_completed_step(CORE(c), &enter); /* Discard for a state outside the domain */
    *enterEventMode = enter ? fmi2True : fmi2False;
    *terminateSimulation = fmi2False;
    return (fmi2Status)status;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time)
{
    CHECK_INSTANCE(c);
    return (fmi2Status)core_set_time(CORE(c), time);
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx)
{
    CHECK_INSTANCE(c);
    return (fmi2Status)core_set_states(CORE(c), x, nx);
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx)
{
    CHECK_INSTANCE(c);
    return (fmi2Status)core_get_derivatives(CORE(c), derivatives, nx);
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni)
{
    CHECK_INSTANCE(c);
    return (fmi2Status)core_get_indicators(CORE(c), eventIndicators, ni);
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx)
{
    CHECK_INSTANCE(c);
    return (fmi2Status)core_get_states(CORE(c), x, nx);
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx)
{
    CHECK_INSTANCE(c);
    return (fmi2Status)core_get_nominals(CORE(c), x_nominal, nx);
}

/* ----------------------------- Co-Simulation ----------------------------- */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    CHECK_INSTANCE(c);
    (void)vr;
    (void)order;
    (void)value;
    return (fmi2Status)core_no_variables(CORE(c), nvr, "fmi2SetRealInputDerivatives (canInterpolateInputs=false)");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    CHECK_INSTANCE(c);
    (void)vr;
    (void)order;
    (void)value;
    return (fmi2Status)core_no_variables(CORE(c), nvr, "fmi2GetRealOutputDerivatives (maxOutputDerivativeOrder=0)");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentCommunicationPoint)
{
    CHECK_INSTANCE(c);
    (void)noSetFMUStatePriorToCurrentCommunicationPoint;
    return (fmi2Status)core_do_step(CORE(c), currentCommunicationPoint, communicationStepSize);
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    CHECK_INSTANCE(c);
    return (fmi2Status)core_error(CORE(c), "fmi2CancelStep: doStep never returns fmi2Pending");
}

/* Status queries: a NULL pointer is an Error; a kind this FMU does not provide is a Discard that leaves
 * the instance's state unchanged (FMI 2.0 section 4.2.3). */
static fmi2Status status_kind_unavailable(fmi2Component c, const char *call, fmi2StatusKind s)
{
    core_log(CORE(c), ST_DISCARD, CAT_DISCARD, "%s: status kind %d is not available", call, (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    CHECK_INSTANCE(c);
    if (value == NULL) {
        return (fmi2Status)core_error(CORE(c), "fmi2GetStatus: NULL value pointer");
    }
    if (s != fmi2DoStepStatus) {
        return status_kind_unavailable(c, "fmi2GetStatus", s);
    }
    *value = fmi2OK;
    return fmi2OK;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    CHECK_INSTANCE(c);
    if (value == NULL) {
        return (fmi2Status)core_error(CORE(c), "fmi2GetRealStatus: NULL value pointer");
    }
    if (s != fmi2LastSuccessfulTime) {
        return status_kind_unavailable(c, "fmi2GetRealStatus", s);
    }
    *value = CORE(c)->s.last_successful_time;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    CHECK_INSTANCE(c);
    if (value == NULL) {
        return (fmi2Status)core_error(CORE(c), "fmi2GetIntegerStatus: NULL value pointer");
    }
    return status_kind_unavailable(c, "fmi2GetIntegerStatus", s);
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    CHECK_INSTANCE(c);
    if (value == NULL) {
        return (fmi2Status)core_error(CORE(c), "fmi2GetBooleanStatus: NULL value pointer");
    }
    if (s != fmi2Terminated) {
        return status_kind_unavailable(c, "fmi2GetBooleanStatus", s);
    }
    *value = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    CHECK_INSTANCE(c);
    if (value == NULL) {
        return (fmi2Status)core_error(CORE(c), "fmi2GetStringStatus: NULL value pointer");
    }
    return status_kind_unavailable(c, "fmi2GetStringStatus", s);
}
