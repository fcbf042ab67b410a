/*
 * fmi3_wrapper.h - types of the FMI 3.0 variable table (model_config3.h) of the
 * generic FMI 3.0 co-simulation wrapper fmi3_wrapper.c.
 *
 * An FMI 3.0 variable is a scalar row, or a run of consecutive rows (a 1-D array
 * with <Dimension>), of the FMI 2.0 variable table of model_config.h, whose row
 * types are those of fmi2_wrapper.h (CfgVariable: kind, index into p/u/y, type,
 * variability, start, min, max). Value reference 0 is the independent variable
 * time (first = -1). With Model Exchange the variables der(<state>) (first = -2)
 * follow, each the derivative of a state variable (xc: the index in x_c and
 * dx_c/dt of its first element). Portable C99.
 */
#ifndef RNSFMU_FMI3_WRAPPER_H
#define RNSFMU_FMI3_WRAPPER_H

#include "fmi2_wrapper.h" /* the row types of model_config.h; no FMI 2.0 API */

/* How FMI 3.0 reads and writes the variable (FMI 3.0 section 2.4.7). */
typedef enum {
    CFG3_FLOAT64 = 0,    /* fmi3Get/SetFloat64 (rows of type Real) */
    CFG3_INT32 = 1,      /* fmi3Get/SetInt32 (Integer) */
    CFG3_BOOLEAN = 2,    /* fmi3Get/SetBoolean (Boolean) */
    CFG3_ENUMERATION = 3 /* fmi3Get/SetInt64 (an Integer option with an EnumerationType) */
} Cfg3Type;

typedef struct {
    unsigned int vr;     /* FMI 3.0 value reference (== position in CFG3_VARIABLES) */
    int first;           /* first row of CFG_VARIABLES; -1: time; -2: a der() variable (Model Exchange) */
    unsigned int count;  /* number of elements (rows first .. first + count - 1) */
    Cfg3Type type;
    int xc;              /* a continuous state: its first index in x_c; a der() variable: in dx_c/dt;
                            else -1 */
    const char *name;
} Cfg3Variable;

#endif /* RNSFMU_FMI3_WRAPPER_H */
