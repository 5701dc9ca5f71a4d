/*
 * A stand-in for libHD (the OpenHaptics HD API runtime), for the tests of hapticsub_ros.
 *
 * This is a test double written by the hapticsub_ros project from the documented
 * semantics of the HD API (function names, enum values and the frame / scheduler model
 * of the OpenHaptics reference). It is not, and contains nothing of, the vendor's code.
 *
 * What it does: hdInitDevice returns handle 1 (or HD_INVALID_HANDLE with
 * HDSTANDIN_NO_DEVICE=1, hdGetError then reporting HD_DEVICE_FAULT); hdStartScheduler
 * runs a 1 kHz servo thread that calls the scheduled callbacks; the device reports a
 * scripted tip (HDSTANDIN_TIP="x y z" in mm, device frame), buttons, and nominal force
 * limits; every hdSetDoublev(HD_CURRENT_FORCE) is appended to HDSTANDIN_LOG as
 * "force <in_frame> fx fy fz"; frames as "begin" / "end". HDSTANDIN_ERROR="tick code"
 * makes hdGetError return that code once, at that servo tick (warm motors 0x200,
 * exceeded force 0x201, ...).
 */
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

typedef unsigned int HHD;
typedef unsigned int HDenum;
typedef unsigned int HDerror;
typedef unsigned int HDCallbackCode;
typedef HDCallbackCode (*HDSchedulerCallback)(void *data);
typedef struct { HDerror errorCode; int internalErrorCode; HHD hHD; } HDErrorInfo;

#define HD_INVALID_HANDLE 0xFFFFFFFFu
#define HD_DEVICE_FAULT 0x0300
#define HD_CALLBACK_CONTINUE 1
#define HD_CURRENT_BUTTONS 0x2000
#define HD_CURRENT_POSITION 0x2050
#define HD_CURRENT_TRANSFORM 0x2052
#define HD_NOMINAL_MAX_FORCE 0x2603
#define HD_NOMINAL_MAX_CONTINUOUS_FORCE 0x2604
#define HD_CURRENT_FORCE 0x2700
#define HD_DEVICE_MODEL_TYPE 0x2501
#define HD_DEVICE_VENDOR 0x2503
#define HD_CALIBRATION_OK 0x5000
#define MAX_CALLBACKS 8

static HDSchedulerCallback callbacks[MAX_CALLBACKS];
static void *callback_data[MAX_CALLBACKS];
static int n_callbacks, running, in_frame, device_ok;
static long tick, error_tick = -1;
static HDerror pending_error, injected_error;
static pthread_t servo;
static pthread_mutex_t lock = PTHREAD_MUTEX_INITIALIZER;
static FILE *log_file;

/* HDSTANDIN_LOADED=path: the library writes that file when a process loads it (the tests
 * check that only the openhaptics backend loads the runtime). */
__attribute__((constructor)) static void loaded(void) {
    const char *path = getenv("HDSTANDIN_LOADED");
    FILE *f = path ? fopen(path, "w") : NULL;
    if (f) { fputs("loaded\n", f); fclose(f); }
}

static void say(const char *fmt, double a, double b, double c) {
    if (log_file) { fprintf(log_file, fmt, in_frame, a, b, c); fflush(log_file); }
}

HHD hdInitDevice(const char *name) {
    (void)name;
    const char *path = getenv("HDSTANDIN_LOG"), *err = getenv("HDSTANDIN_ERROR");
    if (path && !log_file) log_file = fopen(path, "a");
    if (err) sscanf(err, "%ld %x", &error_tick, &injected_error);
    device_ok = !(getenv("HDSTANDIN_NO_DEVICE") && atoi(getenv("HDSTANDIN_NO_DEVICE")));
    if (!device_ok) { pending_error = HD_DEVICE_FAULT; return HD_INVALID_HANDLE; }
    return 1;
}

HDErrorInfo hdGetError(void) {
    HDErrorInfo info = {pending_error, 0, 1};
    pending_error = 0;
    return info;
}

HHD hdGetCurrentDevice(void) { return 1; }
void hdMakeCurrentDevice(HHD h) { (void)h; }
void hdEnable(HDenum cap) { (void)cap; }
void hdDisable(HDenum cap) { (void)cap; }
void hdDisableDevice(HHD h) { (void)h; if (log_file) { fprintf(log_file, "disabled\n"); fflush(log_file); } }
/* HDSTANDIN_CALIBRATION=5001 (needs update) or 5002 (needs manual input), in hex. */
unsigned int hdCheckCalibration(void) {
    const char *env = getenv("HDSTANDIN_CALIBRATION");
    return env ? (unsigned int)strtoul(env, NULL, 16) : HD_CALIBRATION_OK;
}

void hdBeginFrame(HHD h) { (void)h; in_frame = 1; if (log_file) fprintf(log_file, "begin\n"); }
void hdEndFrame(HHD h) { (void)h; in_frame = 0; if (log_file) { fprintf(log_file, "end\n"); fflush(log_file); } }

const char *hdGetString(HDenum what) {
    return what == HD_DEVICE_VENDOR ? "hapticsub stand-in" : "Touch (stand-in)";
}

void hdGetDoublev(HDenum what, double *out) {
    double tip[3] = {0.0, 0.0, 0.0};
    const char *env = getenv("HDSTANDIN_TIP");
    if (env) sscanf(env, "%lf %lf %lf", &tip[0], &tip[1], &tip[2]);
    if (what == HD_CURRENT_TRANSFORM) {       /* column-major 4x4, identity rotation */
        memset(out, 0, 16 * sizeof(double));
        out[0] = out[5] = out[10] = out[15] = 1.0;
        out[12] = tip[0]; out[13] = tip[1]; out[14] = tip[2];
    } else if (what == HD_CURRENT_POSITION) {
        memcpy(out, tip, sizeof tip);
    } else if (what == HD_NOMINAL_MAX_FORCE) {
        out[0] = 3.3;
    } else if (what == HD_NOMINAL_MAX_CONTINUOUS_FORCE) {
        out[0] = 0.88;
    }
}

void hdGetIntegerv(HDenum what, int *out) { if (what == HD_CURRENT_BUTTONS) out[0] = 1; }

void hdSetDoublev(HDenum what, const double *value) {
    if (what == HD_CURRENT_FORCE) say("force %d %.9g %.9g %.9g\n", value[0], value[1], value[2]);
}

unsigned long hdScheduleAsynchronous(HDSchedulerCallback cb, void *data, unsigned short prio) {
    (void)prio;
    pthread_mutex_lock(&lock);
    if (n_callbacks < MAX_CALLBACKS) { callbacks[n_callbacks] = cb; callback_data[n_callbacks++] = data; }
    pthread_mutex_unlock(&lock);
    return (unsigned long)n_callbacks;
}

void hdUnschedule(unsigned long id) {
    pthread_mutex_lock(&lock);
    if (id >= 1 && (int)id <= n_callbacks) callbacks[id - 1] = NULL;
    pthread_mutex_unlock(&lock);
}

static void *servo_loop(void *arg) {
    (void)arg;
    struct timespec period = {0, 1000000};
    while (running) {
        pthread_mutex_lock(&lock);
        tick++;
        if (tick == error_tick) pending_error = injected_error;
        for (int i = 0; i < n_callbacks; i++)
            if (callbacks[i] && callbacks[i](callback_data[i]) != HD_CALLBACK_CONTINUE)
                callbacks[i] = NULL;
        pthread_mutex_unlock(&lock);
        nanosleep(&period, NULL);
    }
    return NULL;
}

void hdStartScheduler(void) {
    if (!running) { running = 1; pthread_create(&servo, NULL, servo_loop, NULL); }
}

void hdStopScheduler(void) {
    if (running) { running = 0; pthread_join(servo, NULL); }
    if (log_file) { fprintf(log_file, "stopped\n"); fflush(log_file); }
}
