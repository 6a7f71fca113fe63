/* FMI 3.0 Co-Simulation + Model Exchange glue over the shared core (unity build). */
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "fmu_core.c"

typedef struct {
    Instance core;
    fmi3InstanceEnvironment environment;
    fmi3LogMessageCallback log_message;
    int early_return_allowed;
} Fmi3Instance;

static void fmi3_forward_log(void *instance, int status, const char *category, const char *message)
{
    Fmi3Instance *c = (Fmi3Instance *)instance;
    if (c->log_message != NULL) {
        c->log_message(c->environment, (fmi3Status)status, category, message);
    }
}

#define CORE(c) (&((Fmi3Instance *)(c))->core)
#define CHECK_INSTANCE(c)                                                                                      \
    do {                                                                                                       \
        if ((c) == NULL) return fmi3Error;                                                                     \
    } while (0)

static Fmi3Instance *fmi3_new(fmi3String instanceName, fmi3String token, fmi3Boolean loggingOn,
                              fmi3InstanceEnvironment environment, fmi3LogMessageCallback logMessage,
                              int is_cosimulation)
{
    Fmi3Instance *c;
    char problem[300];
    if (instanceName == NULL) {
        return NULL;
    }
    if (token == NULL || strcmp(token, INSTANTIATION_TOKEN) != 0) {
        if (logMessage != NULL) {
            logMessage(environment, fmi3Error, "logStatusError",
                       "fmi3Instantiate: wrong instantiationToken (expected " INSTANTIATION_TOKEN ")");
        }
        return NULL;
    }
    if (core_build_problem(problem, sizeof problem) != NULL) {
        if (logMessage != NULL) {
            char message[400];
            snprintf(message, sizeof message, "fmi3Instantiate: the FMU refuses to start: %s", problem);
            logMessage(environment, fmi3Error, "logStatusError", message);
        }
        return NULL;
    }
    c = (Fmi3Instance *)calloc(1, sizeof *c);
    if (c == NULL) {
        return NULL;
    }
    core_init(&c->core, instanceName, is_cosimulation, loggingOn);
    c->environment = environment;
    c->log_message = logMessage;
    c->core.log_function = fmi3_forward_log;
    return c;
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[])
{
    CHECK_INSTANCE(instance);
    return (fmi3Status)core_set_debug_logging(CORE(instance), loggingOn, nCategories, categories);
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage)
{
    (void)resourcePath;
    (void)visible;
#if HAS_MODEL_EXCHANGE
    return fmi3_new(instanceName, instantiationToken, loggingOn, instanceEnvironment, logMessage, 0);
#else
    (void)instanceName;
    (void)instantiationToken;
    (void)loggingOn;
    if (logMessage != NULL) {
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "fmi3InstantiateModelExchange: this FMU supports Co-Simulation only");
    }
    return NULL;
#endif
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate)
{
    Fmi3Instance *c;
    (void)resourcePath;
    (void)visible;
    (void)requiredIntermediateVariables;
    (void)nRequiredIntermediateVariables;
    (void)intermediateUpdate;
    if (eventModeUsed) {
        if (logMessage != NULL) {
            logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                       "fmi3InstantiateCoSimulation: eventModeUsed = true but hasEventMode = false");
        }
        return NULL;
    }
    c = fmi3_new(instanceName, instantiationToken, loggingOn, instanceEnvironment, logMessage, 1);
    if (c != NULL) {
        c->early_return_allowed = earlyReturnAllowed ? 1 : 0;
    }
    return c;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage,
                                               fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption)
{
    (void)instanceName;
    (void)instantiationToken;
    (void)resourcePath;
    (void)visible;
    (void)loggingOn;
    (void)clockUpdate;
    (void)lockPreemption;
    (void)unlockPreemption;
    if (logMessage != NULL) {
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "fmi3InstantiateScheduledExecution: Scheduled Execution is not supported");
    }
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance)
{
    if (instance != NULL) {
        core_free_all_states(CORE(instance)); /* FMU states the importer did not free */
    }
    free(instance);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    CHECK_INSTANCE(instance);
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    return (fmi3Status)core_enter_initialization(CORE(instance), startTime);
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance)
{
    CHECK_INSTANCE(instance);
    return (fmi3Status)core_exit_initialization(CORE(instance));
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance)
{
    CHECK_INSTANCE(instance);
    if (!core_mode_ok(CORE(instance), BIT(MODE_CONTINUOUS) | BIT(MODE_EVENT), "fmi3EnterEventMode")) {
        return fmi3Error;
    }
    CORE(instance)->s.mode = MODE_EVENT;
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance instance)
{
    CHECK_INSTANCE(instance);
    return (fmi3Status)core_terminate(CORE(instance));
}

fmi3Status fmi3Reset(fmi3Instance instance)
{
    CHECK_INSTANCE(instance);
    return (fmi3Status)core_reset(CORE(instance));
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Float64 values[], size_t nValues)
{
    CHECK_INSTANCE(instance);
    if (nValues != nValueReferences) {
        return (fmi3Status)core_error(CORE(instance), "fmi3GetFloat64: nValues = %zu, expected %zu (all scalar)",
                                      nValues, nValueReferences);
    }
    return (fmi3Status)core_get_real(CORE(instance), valueReferences, nValueReferences, values);
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Float64 values[], size_t nValues)
{
    CHECK_INSTANCE(instance);
    if (nValues != nValueReferences) {
        return (fmi3Status)core_error(CORE(instance), "fmi3SetFloat64: nValues = %zu, expected %zu (all scalar)",
                                      nValues, nValueReferences);
    }
    return (fmi3Status)core_set_real(CORE(instance), valueReferences, nValueReferences, values);
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Int32 values[], size_t nValues)
{
    CHECK_INSTANCE(instance);
    if (nValues != nValueReferences) {
        return (fmi3Status)core_error(CORE(instance), "fmi3GetInt32: nValues = %zu, expected %zu (all scalar)",
                                      nValues, nValueReferences);
    }
    return (fmi3Status)core_get_int(CORE(instance), valueReferences, nValueReferences, values);
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Int32 values[], size_t nValues)
{
    CHECK_INSTANCE(instance);
    if (nValues != nValueReferences) {
        return (fmi3Status)core_error(CORE(instance), "fmi3SetInt32: nValues = %zu, expected %zu (all scalar)",
                                      nValues, nValueReferences);
    }
    return (fmi3Status)core_set_int(CORE(instance), valueReferences, nValueReferences, values);
}

/* Types without variables in these FMUs: only empty calls succeed. */
#define NO_VARIABLES_GET(NAME, TYPE)                                                                          \
    fmi3Status NAME(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, \
                    TYPE values[], size_t nValues)                                                             \
    {                                                                                                          \
        CHECK_INSTANCE(instance);                                                                              \
        (void)valueReferences;                                                                                 \
        (void)values;                                                                                          \
        (void)nValues;                                                                                         \
        return (fmi3Status)core_no_variables(CORE(instance), nValueReferences, #NAME);                        \
    }
#define NO_VARIABLES_SET(NAME, TYPE)                                                                          \
    fmi3Status NAME(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, \
                    const TYPE values[], size_t nValues)                                                       \
    {                                                                                                          \
        CHECK_INSTANCE(instance);                                                                              \
        (void)valueReferences;                                                                                 \
        (void)values;                                                                                          \
        (void)nValues;                                                                                         \
        return (fmi3Status)core_no_variables(CORE(instance), nValueReferences, #NAME);                        \
    }

NO_VARIABLES_GET(fmi3GetFloat32, fmi3Float32)
NO_VARIABLES_GET(fmi3GetInt8, fmi3Int8)
NO_VARIABLES_GET(fmi3GetUInt8, fmi3UInt8)
NO_VARIABLES_GET(fmi3GetInt16, fmi3Int16)
NO_VARIABLES_GET(fmi3GetUInt16, fmi3UInt16)
NO_VARIABLES_GET(fmi3GetUInt32, fmi3UInt32)
NO_VARIABLES_GET(fmi3GetInt64, fmi3Int64)
NO_VARIABLES_GET(fmi3GetUInt64, fmi3UInt64)
NO_VARIABLES_GET(fmi3GetBoolean, fmi3Boolean)
NO_VARIABLES_GET(fmi3GetString, fmi3String)
NO_VARIABLES_SET(fmi3SetFloat32, fmi3Float32)
NO_VARIABLES_SET(fmi3SetInt8, fmi3Int8)
NO_VARIABLES_SET(fmi3SetUInt8, fmi3UInt8)
NO_VARIABLES_SET(fmi3SetInt16, fmi3Int16)
NO_VARIABLES_SET(fmi3SetUInt16, fmi3UInt16)
NO_VARIABLES_SET(fmi3SetUInt32, fmi3UInt32)
NO_VARIABLES_SET(fmi3SetInt64, fmi3Int64)
NO_VARIABLES_SET(fmi3SetUInt64, fmi3UInt64)
NO_VARIABLES_SET(fmi3SetBoolean, fmi3Boolean)
NO_VARIABLES_SET(fmi3SetString, fmi3String)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         size_t valueSizes[], fmi3Binary values[], size_t nValues)
{
    CHECK_INSTANCE(instance);
    (void)valueReferences;
    (void)valueSizes;
    (void)values;
    (void)nValues;
    return (fmi3Status)core_no_variables(CORE(instance), nValueReferences, "fmi3GetBinary");
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues)
{
    CHECK_INSTANCE(instance);
    (void)valueReferences;
    (void)valueSizes;
    (void)values;
    (void)nValues;
    return (fmi3Status)core_no_variables(CORE(instance), nValueReferences, "fmi3SetBinary");
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Clock values[])
{
    CHECK_INSTANCE(instance);
    (void)valueReferences;
    (void)values;
    return (fmi3Status)core_no_variables(CORE(instance), nValueReferences, "fmi3GetClock");
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Clock values[])
{
    CHECK_INSTANCE(instance);
    (void)valueReferences;
    (void)values;
    return (fmi3Status)core_no_variables(CORE(instance), nValueReferences, "fmi3SetClock");
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                               size_t *nDependencies)
{
    CHECK_INSTANCE(instance);
    (void)nDependencies;
    return (fmi3Status)core_error(CORE(instance),
                                  "fmi3GetNumberOfVariableDependencies(%u): providesPerElementDependencies = false; "
                                  "the dependencies are in modelDescription.xml",
                                  valueReference);
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies)
{
    CHECK_INSTANCE(instance);
    (void)elementIndicesOfDependent;
    (void)independents;
    (void)elementIndicesOfIndependents;
    (void)dependencyKinds;
    (void)nDependencies;
    return (fmi3Status)core_error(CORE(instance),
                                  "fmi3GetVariableDependencies(%u): providesPerElementDependencies = false", dependent);
}

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    CHECK_INSTANCE(instance);
    return (fmi3Status)core_get_state(CORE(instance), FMUState);
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState)
{
    CHECK_INSTANCE(instance);
    return (fmi3Status)core_set_state(CORE(instance), FMUState);
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    CHECK_INSTANCE(instance);
    return (fmi3Status)core_free_state(CORE(instance), FMUState);
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size)
{
    CHECK_INSTANCE(instance);
    (void)FMUState;
    if (size == NULL) {
        return (fmi3Status)core_error(CORE(instance), "fmi3SerializedFMUStateSize: NULL size pointer");
    }
    *size = core_serialized_size();
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size)
{
    CHECK_INSTANCE(instance);
    return (fmi3Status)core_serialize(CORE(instance), FMUState, serializedState, size);
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState)
{
    CHECK_INSTANCE(instance);
    return (fmi3Status)core_deserialize(CORE(instance), serializedState, size, FMUState);
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                        size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns,
                                        const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[],
                                        size_t nSensitivity)
{
    CHECK_INSTANCE(instance);
    if (nSeed != nKnowns || nSensitivity != nUnknowns) {
        return (fmi3Status)core_error(CORE(instance),
                                      "fmi3GetDirectionalDerivative: nSeed = %zu and nSensitivity = %zu must equal "
                                      "nKnowns = %zu and nUnknowns = %zu (all variables are scalar)",
                                      nSeed, nSensitivity, nKnowns, nUnknowns);
    }
    return (fmi3Status)core_directional(CORE(instance), unknowns, nUnknowns, knowns, nKnowns, seed, sensitivity);
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                    size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity)
{
    CHECK_INSTANCE(instance);
    (void)unknowns;
    (void)nUnknowns;
    (void)knowns;
    (void)nKnowns;
    (void)seed;
    (void)nSeed;
    (void)sensitivity;
    (void)nSensitivity;
    return (fmi3Status)core_error(CORE(instance), "fmi3GetAdjointDerivative: providesAdjointDerivatives = false");
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance)
{
    CHECK_INSTANCE(instance);
    return (fmi3Status)core_error(CORE(instance), "fmi3EnterConfigurationMode: this FMU has no structural parameters");
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance)
{
    CHECK_INSTANCE(instance);
    return (fmi3Status)core_error(CORE(instance), "fmi3ExitConfigurationMode: this FMU has no structural parameters");
}

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[])
{
    CHECK_INSTANCE(instance);
    (void)valueReferences;
    (void)intervals;
    (void)qualifiers;
    return (fmi3Status)core_no_variables(CORE(instance), nValueReferences, "fmi3GetIntervalDecimal");
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[])
{
    CHECK_INSTANCE(instance);
    (void)valueReferences;
    (void)counters;
    (void)resolutions;
    (void)qualifiers;
    return (fmi3Status)core_no_variables(CORE(instance), nValueReferences, "fmi3GetIntervalFraction");
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Float64 shifts[])
{
    CHECK_INSTANCE(instance);
    (void)valueReferences;
    (void)shifts;
    return (fmi3Status)core_no_variables(CORE(instance), nValueReferences, "fmi3GetShiftDecimal");
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[])
{
    CHECK_INSTANCE(instance);
    (void)valueReferences;
    (void)counters;
    (void)resolutions;
    return (fmi3Status)core_no_variables(CORE(instance), nValueReferences, "fmi3GetShiftFraction");
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, const fmi3Float64 intervals[])
{
    CHECK_INSTANCE(instance);
    (void)valueReferences;
    (void)intervals;
    return (fmi3Status)core_no_variables(CORE(instance), nValueReferences, "fmi3SetIntervalDecimal");
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[])
{
    CHECK_INSTANCE(instance);
    (void)valueReferences;
    (void)counters;
    (void)resolutions;
    return (fmi3Status)core_no_variables(CORE(instance), nValueReferences, "fmi3SetIntervalFraction");
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Float64 shifts[])
{
    CHECK_INSTANCE(instance);
    (void)valueReferences;
    (void)shifts;
    return (fmi3Status)core_no_variables(CORE(instance), nValueReferences, "fmi3SetShiftDecimal");
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3UInt64 counters[],
                                const fmi3UInt64 resolutions[])
{
    CHECK_INSTANCE(instance);
    (void)valueReferences;
    (void)counters;
    (void)resolutions;
    return (fmi3Status)core_no_variables(CORE(instance), nValueReferences, "fmi3SetShiftFraction");
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance)
{
    CHECK_INSTANCE(instance);
    return fmi3OK;
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime)
{
    int x_changed = 0;
    Status status;
    CHECK_INSTANCE(instance);
    status = core_update_discrete(CORE(instance), &x_changed, "fmi3UpdateDiscreteStates");
    if (discreteStatesNeedUpdate) *discreteStatesNeedUpdate = fmi3False; /* the whole iteration ran here */
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (nominalsOfContinuousStatesChanged) *nominalsOfContinuousStatesChanged = fmi3False;
    if (valuesOfContinuousStatesChanged) *valuesOfContinuousStatesChanged = x_changed ? fmi3True : fmi3False;
    if (nextEventTimeDefined) *nextEventTimeDefined = fmi3False;
    if (nextEventTime) *nextEventTime = 0.0;
    return (fmi3Status)status;
}

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance)
{
    CHECK_INSTANCE(instance);
    if (!core_mode_ok(CORE(instance), BIT(MODE_EVENT), "fmi3EnterContinuousTimeMode")) {
        return fmi3Error;
    }
    CORE(instance)->s.mode = MODE_CONTINUOUS;
    return fmi3OK;
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation)
{
    int enter = 0;
    Status status;
    CHECK_INSTANCE(instance);
    (void)noSetFMUStatePriorToCurrentPoint;
    if (enterEventMode == NULL || terminateSimulation == NULL) {
        return (fmi3Status)core_error(CORE(instance), "fmi3CompletedIntegratorStep: NULL output pointer");
    }
    status = core_completed_step(CORE(instance), &enter); /* Discard for a state outside the domain */
    *enterEventMode = enter ? fmi3True : fmi3False;
    *terminateSimulation = fmi3False;
    return (fmi3Status)status;
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time)
{
    CHECK_INSTANCE(instance);
    return (fmi3Status)core_set_time(CORE(instance), time);
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates)
{
    CHECK_INSTANCE(instance);
    return (fmi3Status)core_set_states(CORE(instance), continuousStates, nContinuousStates);
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates)
{
    CHECK_INSTANCE(instance);
    return (fmi3Status)core_get_derivatives(CORE(instance), derivatives, nContinuousStates);
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators)
{
    CHECK_INSTANCE(instance);
    return (fmi3Status)core_get_indicators(CORE(instance), eventIndicators, nEventIndicators);
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates)
{
    CHECK_INSTANCE(instance);
    return (fmi3Status)core_get_states(CORE(instance), continuousStates, nContinuousStates);
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t nContinuousStates)
{
    CHECK_INSTANCE(instance);
    return (fmi3Status)core_get_nominals(CORE(instance), nominals, nContinuousStates);
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators)
{
    CHECK_INSTANCE(instance);
    if (nEventIndicators == NULL) {
        return (fmi3Status)core_error(CORE(instance), "fmi3GetNumberOfEventIndicators: NULL pointer");
    }
    *nEventIndicators = (size_t)NZ;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates)
{
    CHECK_INSTANCE(instance);
    if (nContinuousStates == NULL) {
        return (fmi3Status)core_error(CORE(instance), "fmi3GetNumberOfContinuousStates: NULL pointer");
    }
    *nContinuousStates = IS_DISCRETE ? 0 : (size_t)NX;
    return fmi3OK;
}

fmi3Status fmi3EnterStepMode(fmi3Instance instance)
{
    CHECK_INSTANCE(instance);
    return (fmi3Status)core_error(CORE(instance), "fmi3EnterStepMode: hasEventMode = false");
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues)
{
    CHECK_INSTANCE(instance);
    (void)valueReferences;
    (void)orders;
    (void)values;
    (void)nValues;
    return (fmi3Status)core_no_variables(CORE(instance), nValueReferences,
                                         "fmi3GetOutputDerivatives (maxOutputDerivativeOrder = 0)");
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                      fmi3Float64 *lastSuccessfulTime)
{
    Instance *core;
    Status status;
    CHECK_INSTANCE(instance);
    core = CORE(instance);
    (void)noSetFMUStatePriorToCurrentPoint;
    status = core_do_step(core, currentCommunicationPoint, communicationStepSize);
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (lastSuccessfulTime) *lastSuccessfulTime = core->s.last_successful_time;
    /* Early return is reserved for events (mightReturnEarlyFromDoStep = false): a solver that cannot meet
     * its tolerance returns fmi3Discard at lastSuccessfulTime, with the reason logged by the core, so that
     * a master rolls back or reduces its step instead of retrying from lastSuccessfulTime forever. */
    if (earlyReturn) *earlyReturn = fmi3False;
    return (fmi3Status)status;
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime)
{
    CHECK_INSTANCE(instance);
    (void)activationTime;
    return (fmi3Status)core_error(CORE(instance), "fmi3ActivateModelPartition(%u): Scheduled Execution is not supported",
                                  clockReference);
}
