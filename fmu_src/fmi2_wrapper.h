/*
 * fmi2_wrapper.h - types shared by the generic FMI 2.0 co-simulation wrapper
 * (fmi2_wrapper.c) and the per-FMU configuration header (model_config.h) that
 * rnsfmu.fmu.builder generates.
 *
 * The wrapper is written once; everything model-specific is data in
 * model_config.h: the variable table, the sizes of p, u, y, x, the GUID and
 * its FNV-1a 32 hash CFG_GUID_HASH (the per-FMU instance tag, see
 * fmi2_wrapper.c), the names of the CasADi-generated entry points and their
 * work-array sizes. model_config.h is included after <math.h> (its table uses
 * HUGE_VAL). Portable C99: no POSIX calls, no compiler extensions.
 */
#ifndef RNSFMU_FMI2_WRAPPER_H
#define RNSFMU_FMI2_WRAPPER_H

/* Where a variable lives: p (parameters), u (inputs) or y (outputs); the
 * Model Exchange derivatives der(x_c[i]) (dx_c/dt, index i) are not rows of
 * model_config.h's table: fmi2_wrapper.c describes them with this kind. */
typedef enum {
    CFG_KIND_PARAMETER = 0,
    CFG_KIND_INPUT = 1,
    CFG_KIND_OUTPUT = 2,
    CFG_KIND_DERIVATIVE = 3
} CfgKind;

/* FMI 2.0 base type of the variable. All values travel as doubles inside. */
typedef enum {
    CFG_TYPE_REAL = 0,
    CFG_TYPE_INTEGER = 1,
    CFG_TYPE_BOOLEAN = 2
} CfgType;

/* FMI 2.0 variability (section 2.2.7). Parameters are fixed or tunable,
 * inputs and outputs continuous (Real only) or discrete. */
typedef enum {
    CFG_VAR_FIXED = 0,
    CFG_VAR_TUNABLE = 1,
    CFG_VAR_DISCRETE = 2,
    CFG_VAR_CONTINUOUS = 3
} CfgVariability;

/* One row of the variable table; the value reference is the row index. */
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

#endif /* RNSFMU_FMI2_WRAPPER_H */
