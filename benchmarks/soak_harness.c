/* Soak harness for the C export (benchmarks/soak.py): a 1 kHz control loop on a simulated plant, with sensor faults.
 *
 * Written against the export's public interface only:
 *     int periodic_ds_velocity(const double *x, double *v);
 * (x, v of length 2; returns 1 and v = 0 for a non-finite x).  The harness is the robot's side of the loop: it
 * keeps the last command and limits its change to max_acceleration * dt per step and its norm to the speed
 * bound, as periodic_ds.control.Controller does, and commands a stop (within the acceleration limit) while the
 * sensor reads NaN.  The plant integrates the command: x += u dt.
 *
 * Usage: soak_harness STEPS DT MAX_ACC MAX_SPEED SCHEDULE LOOP X0 X1 REACQ_BOUND REACQ_WINDOW
 *   SCHEDULE: text, one fault per line: "start kind duration p0 p1" (kind 0 NaN in coordinate mask p0, 1 spike
 *             of offset (p0, p1), 2 stale, 3 jump of the true state to (p0, p1)); sorted by start.
 *   LOOP:     text, "x y" per line: points along the learned loop (distance to the loop = to the nearest one).
 *   REACQ_BOUND: distance (user units) that counts as back on the loop; REACQ_WINDOW: steps allowed for it.
 * Prints one JSON object: counts, the largest speed and step change relative to their bounds, per-fault
 * re-acquisition steps (the first sample within the bound; -1: not within the window) and stay steps (from
 * which on every sample of the window is within it; -1: never), distance statistics, and the loop's wall time.
 */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

int periodic_ds_velocity(const double *x, double *v);

typedef struct {
    long start, duration;
    int kind;
    double p0, p1;
} fault_t;

static double loop_distance(const double *loop, long n, double x0, double x1)
{
    double best = INFINITY;
    long i;
    for (i = 0; i < n; ++i) {
        double d0 = loop[2 * i] - x0, d1 = loop[2 * i + 1] - x1, d = d0 * d0 + d1 * d1;
        if (d < best) {
            best = d;
        }
    }
    return sqrt(best);
}

/* resident set size in MB (Linux: /proc/self/statm; -1 elsewhere) */
static double rss_mb(void)
{
    long pages = -1, resident = -1;
    FILE *f = fopen("/proc/self/statm", "r");
    if (!f) {
        return -1.0;
    }
    if (fscanf(f, "%ld %ld", &pages, &resident) != 2) {
        resident = -1;
    }
    fclose(f);
    return resident < 0 ? -1.0 : resident * 4096.0 / 1e6;
}

static long read_rows(const char *path, int cols, double **out)
{
    FILE *f = fopen(path, "r");
    long n = 0, cap = 1024;
    double *buf;
    if (!f) {
        fprintf(stderr, "cannot open %s\n", path);
        exit(2);
    }
    buf = malloc(sizeof(double) * cols * cap);
    for (;;) {
        int c, got = 0;
        if (n == cap) {
            cap *= 2;
            buf = realloc(buf, sizeof(double) * cols * cap);
        }
        for (c = 0; c < cols; ++c) {
            got += fscanf(f, "%lf", &buf[cols * n + c]);
        }
        if (got != cols) {
            break;
        }
        ++n;
    }
    fclose(f);
    *out = buf;
    return n;
}

int main(int argc, char **argv)
{
    long steps, n_loop, n_faults, k, next = 0, i;
    double dt, amax, vmax, bound, *loop, *rows, x[2], y[2], u[2] = {0.0, 0.0}, v[2], last_y[2] = {0.0, 0.0};
    double worst_speed = 0.0, worst_step = 0.0, dist_sum = 0.0, dist_max = 0.0, rss_tenth = -1.0, rss_end;
    long window, nonfinite = 0, sensor_bad = 0, n_dist = 0, *reacq, *stay, dist_max_step = -1;
    fault_t *faults, *active = NULL;
    long watch = -1, watch_from = 0; /* the fault whose re-acquisition is being timed, and its end */
    struct timespec t0, t1;

    if (argc != 11) {
        fprintf(stderr, "usage: %s STEPS DT MAX_ACC MAX_SPEED SCHEDULE LOOP X0 X1 REACQ_BOUND REACQ_WINDOW\n", argv[0]);
        return 2;
    }
    steps = atol(argv[1]);
    dt = atof(argv[2]);
    amax = atof(argv[3]);
    vmax = atof(argv[4]);
    n_faults = read_rows(argv[5], 5, &rows);
    n_loop = read_rows(argv[6], 2, &loop);
    x[0] = atof(argv[7]);
    x[1] = atof(argv[8]);
    bound = atof(argv[9]);
    window = atol(argv[10]);
    faults = malloc(sizeof(fault_t) * (n_faults + 1));
    reacq = malloc(sizeof(long) * (n_faults + 1));
    stay = malloc(sizeof(long) * (n_faults + 1));
    for (i = 0; i < n_faults; ++i) {
        faults[i].start = (long)rows[5 * i];
        faults[i].kind = (int)rows[5 * i + 1];
        faults[i].duration = (long)rows[5 * i + 2];
        faults[i].p0 = rows[5 * i + 3];
        faults[i].p1 = rows[5 * i + 4];
        reacq[i] = -1;
        stay[i] = 0;
    }

    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (k = 0; k < steps; ++k) {
        double target[2], d0, d1, norm, reach = amax * dt, speed, step;
        if (k == steps / 10) {
            rss_tenth = rss_mb();
        }
        if (active && k >= active->start + active->duration) {
            active = NULL;
        }
        if (!active && next < n_faults && k == faults[next].start) {
            active = &faults[next];
            if (active->kind == 3) { /* the robot is pushed: the true state jumps */
                x[0] = active->p0;
                x[1] = active->p1;
            }
            watch = next;
            watch_from = active->start + active->duration;
            ++next;
        }
        y[0] = x[0];
        y[1] = x[1];
        if (active) {
            if (active->kind == 0) {
                int mask = (int)active->p0;
                if (mask & 1) y[0] = NAN;
                if (mask & 2) y[1] = NAN;
            } else if (active->kind == 1) {
                y[0] += active->p0;
                y[1] += active->p1;
            } else if (active->kind == 2) {
                y[0] = last_y[0];
                y[1] = last_y[1];
            }
        }
        if (!active || active->kind != 2) {
            last_y[0] = y[0];
            last_y[1] = y[1];
        }
        if (!(isfinite(y[0]) && isfinite(y[1]))) {
            ++sensor_bad;
        }
        periodic_ds_velocity(y, target); /* 0 for a non-finite y: a stop */
        /* the robot side: the acceleration limit, then the speed bound (as Controller does) */
        d0 = target[0] - u[0];
        d1 = target[1] - u[1];
        norm = sqrt(d0 * d0 + d1 * d1);
        v[0] = target[0];
        v[1] = target[1];
        if (norm > reach) {
            v[0] = u[0] + d0 * (reach / norm);
            v[1] = u[1] + d1 * (reach / norm);
        }
        speed = sqrt(v[0] * v[0] + v[1] * v[1]);
        if (speed > vmax) {
            v[0] *= vmax / speed;
            v[1] *= vmax / speed;
        }
        if (!(isfinite(v[0]) && isfinite(v[1]))) {
            ++nonfinite;
            v[0] = v[1] = 0.0;
        }
        speed = sqrt(v[0] * v[0] + v[1] * v[1]);
        step = sqrt((v[0] - u[0]) * (v[0] - u[0]) + (v[1] - u[1]) * (v[1] - u[1]));
        if (speed / vmax > worst_speed) worst_speed = speed / vmax;
        if (step / reach > worst_step) worst_step = step / reach;
        u[0] = v[0];
        u[1] = v[1];
        x[0] += u[0] * dt;
        x[1] += u[1] * dt;
        /* after a fault: the first time within the bound (reacq) and the time after which it stays there (stay),
           sampled every 10 steps over the whole window */
        if (watch >= 0 && k >= watch_from && (k - watch_from) % 10 == 0) {
            if (loop_distance(loop, n_loop, x[0], x[1]) <= bound) {
                if (reacq[watch] < 0) {
                    reacq[watch] = k + 1 - watch_from;
                }
            } else {
                stay[watch] = k + 1 - watch_from + 10;
            }
            if (k - watch_from > window) {
                if (stay[watch] > window) {
                    stay[watch] = -1;
                }
                watch = -1;
            }
        }
        if (k % 1000 == 999 && !active && watch < 0) {
            double d = loop_distance(loop, n_loop, x[0], x[1]);
            dist_sum += d;
            ++n_dist;
            if (d > dist_max) {
                dist_max = d;
                dist_max_step = k;
            }
        }
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    rss_end = rss_mb();

    printf("{\"steps\": %ld, \"wall_seconds\": %.6f, \"nonfinite_commands\": %ld, \"sensor_nonfinite_steps\": %ld,"
           " \"max_speed_ratio\": %.17g, \"max_step_ratio\": %.17g, \"settled_distance_mean\": %.17g,"
           " \"settled_distance_max\": %.17g, \"settled_samples\": %ld, \"final_state\": [%.17g, %.17g],"
           " \"rss_mb_at_tenth\": %.6f, \"rss_mb_at_end\": %.6f, \"settled_distance_max_step\": %ld,"
           " \"reacquisition_steps\": [",
           steps, (t1.tv_sec - t0.tv_sec) + 1e-9 * (t1.tv_nsec - t0.tv_nsec), nonfinite, sensor_bad, worst_speed,
           worst_step, n_dist ? dist_sum / n_dist : 0.0, dist_max, n_dist, x[0], x[1], rss_tenth, rss_end, dist_max_step);
    for (i = 0; i < n_faults; ++i) {
        printf("%s%ld", i ? ", " : "", reacq[i]);
    }
    printf("], \"stay_steps\": [");
    for (i = 0; i < n_faults; ++i) {
        printf("%s%ld", i ? ", " : "", stay[i]);
    }
    printf("]}\n");
    free(rows);
    free(loop);
    free(faults);
    free(reacq);
    free(stay);
    return 0;
}
