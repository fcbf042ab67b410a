/* replay.c -- drive the exported RNS-C law (rnsfmu export-c) with the signals of a recorded run.
 *
 *   rnsfmu export-c rns law                       # law/rns_controller.h, .c, rns_controller_casadi.c
 *   rnsfmu run study1-rns --out run               # run/study1-rns.csv: every signal of the FMU run
 *   cc -std=c99 -O2 -I law examples/c_law/replay.c law/rns_controller.c law/rns_controller_casadi.c -lm -o replay
 *   ./replay run/study1-rns.csv
 *
 * Each row of the CSV holds what the controller FMU saw at t_k (the plant's theta, theta_dot, f_normal and
 * base force, the reference x_des .. f_des) and what it answered (tau_cmd[1..3]). The loop below is what an
 * embedded controller does every sample: fill the inputs, evaluate, apply tau. It prints the largest
 * difference between its torques and the FMU's. No heap, no globals in the law: the caller owns the memory.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rns_controller.h"

#define MAX_COLS 128
#define LINE 16384

static int column(char names[][64], int n, const char *name)
{
    int i;
    for (i = 0; i < n; i++)
        if (strcmp(names[i], name) == 0) return i;
    fprintf(stderr, "replay: the CSV has no column %s\n", name);
    exit(2);
}

int main(int argc, char **argv)
{
    static char line[LINE];
    char names[MAX_COLS][64];
    double row[MAX_COLS], worst = 0.0;
    int n = 0, k, rows = 0;
    int c_theta[3], c_qd[3], c_tau[3], c_f, c_ref[4], c_fb[2];
    const char *ref[4] = {"x_des", "v_des", "a_des", "f_des"};
    char *tok;
    FILE *f;
    rns_controller_inputs_t in;
    rns_controller_outputs_t out;
    rns_controller_workspace_t work;

    if (argc != 2 || (f = fopen(argv[1], "r")) == NULL) {
        fprintf(stderr, "usage: replay RUN.csv (from rnsfmu run)\n");
        return 2;
    }
    if (!fgets(line, LINE, f)) return 2;
    for (tok = strtok(line, ",\r\n"); tok && n < MAX_COLS; tok = strtok(NULL, ",\r\n")) {
        strncpy(names[n], tok, 63);
        names[n++][63] = '\0';
    }
    for (k = 0; k < 3; k++) {
        char name[32];
        sprintf(name, "theta[%d]", k + 1);      c_theta[k] = column(names, n, name);
        sprintf(name, "theta_dot[%d]", k + 1);  c_qd[k] = column(names, n, name);
        sprintf(name, "tau_cmd[%d]", k + 1);    c_tau[k] = column(names, n, name);
    }
    for (k = 0; k < 4; k++) c_ref[k] = column(names, n, ref[k]);
    c_f = column(names, n, "f_normal");
    c_fb[0] = column(names, n, "base_force_x");
    c_fb[1] = column(names, n, "base_force_z");

    rns_controller_set_defaults(&in);            /* gains and arm model: the study's values */
    while (fgets(line, LINE, f)) {
        int i = 0;
        for (tok = strtok(line, ",\r\n"); tok && i < n; tok = strtok(NULL, ",\r\n")) row[i++] = atof(tok);
        if (i != n) continue;
        for (k = 0; k < 3; k++) {
            in.theta[k] = row[c_theta[k]];
            in.theta_dot[k] = row[c_qd[k]];
        }
        in.f_meas[0] = row[c_f];
        in.x_des[0] = row[c_ref[0]];
        in.v_des[0] = row[c_ref[1]];
        in.a_des[0] = row[c_ref[2]];
        in.f_des[0] = row[c_ref[3]];
        in.base_force[0] = row[c_fb[0]];
        in.base_force[1] = row[c_fb[1]];
        if (rns_controller_evaluate(&in, &out, &work) != 0) {
            fprintf(stderr, "replay: evaluation failed at row %d\n", rows + 1);
            return 1;
        }
        for (k = 0; k < 3; k++) {
            double d = fabs(out.tau[k] - row[c_tau[k]]);
            if (d > worst) worst = d;
        }
        rows++;
    }
    fclose(f);
    printf("rows %d, max |tau - tau_fmu| = %.3g N.m\n", rows, worst);
    return rows > 0 ? 0 : 1;
}
