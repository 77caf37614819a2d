/* A stand-in for OpenHaptics' libHD (the handful of hd* calls hsastudy's Touch bridge uses),
 * so the bridge's own code runs in CI without a device. Built by tests/test_touch.py:
 *
 *     gcc -shared -fPIC -O2 -o libHD.so hd_stub.c -lpthread -lm    (-DREDUCED: see below)
 *
 * The "device" is a stylus at a position the test sets (stub_set_state, millimetres and
 * button bits, as HD reports them) and a motor that applies, at each hdEndFrame, the force
 * set in that frame while force output is enabled. A scheduler thread calls the scheduled
 * callbacks every millisecond, as the servo loop does. Test hooks: stub_applied_force,
 * stub_max_norm (the largest force ever applied), stub_frames. */
#include <math.h>
#include <pthread.h>
#include <string.h>
#include <time.h>

typedef unsigned int HHD;
typedef unsigned int HDenum;
typedef unsigned int HDCallbackCode;
typedef unsigned short HDushort;
typedef unsigned long HDSchedulerHandle;
typedef HDCallbackCode (*HDSchedulerCallback)(void *);
typedef struct { unsigned int errorCode; int internalErrorCode; HHD hHD; } HDErrorInfo;

#define HD_CURRENT_BUTTONS 0x2000
#define HD_CURRENT_POSITION 0x2050
#define HD_NOMINAL_MAX_FORCE 0x2603
#define HD_NOMINAL_MAX_CONTINUOUS_FORCE 0x2604
#define HD_CURRENT_FORCE 0x2700
#define HD_FORCE_OUTPUT 0x4000
#define MAX_CALLBACKS 8

static pthread_mutex_t lock = PTHREAD_MUTEX_INITIALIZER;
static double position_mm[3], pending[3], applied[3], max_norm;
static int buttons, force_enabled, running;
static long frames;
static HDSchedulerCallback callbacks[MAX_CALLBACKS];
static void *user_data[MAX_CALLBACKS];
static pthread_t scheduler;

HHD hdInitDevice(const char *name) { (void)name; return 1; }
void hdEnable(HDenum cap) { if (cap == HD_FORCE_OUTPUT) force_enabled = 1; }
#ifndef REDUCED /* -DREDUCED: a stand-in without the optional calls, not reporting its limit */
void hdDisableDevice(HHD h) { (void)h; }
HDErrorInfo hdGetError(void) { HDErrorInfo e = {0, 0, 0}; return e; }
#endif

void hdBeginFrame(HHD h) { (void)h; }
void hdEndFrame(HHD h) {
    (void)h;
    pthread_mutex_lock(&lock);
    for (int i = 0; i < 3; i++) applied[i] = force_enabled ? pending[i] : 0.0;
    double n = sqrt(applied[0] * applied[0] + applied[1] * applied[1] + applied[2] * applied[2]);
    if (n > max_norm) max_norm = n;
    frames++;
    pthread_mutex_unlock(&lock);
}

void hdGetDoublev(HDenum what, double *v) {
    pthread_mutex_lock(&lock);
    if (what == HD_CURRENT_POSITION) memcpy(v, position_mm, sizeof position_mm);
#ifndef REDUCED
    if (what == HD_NOMINAL_MAX_CONTINUOUS_FORCE) v[0] = 0.88; /* the Touch's, N */
    if (what == HD_NOMINAL_MAX_FORCE) v[0] = 3.3;
#endif
    pthread_mutex_unlock(&lock);
}
void hdGetIntegerv(HDenum what, int *v) { if (what == HD_CURRENT_BUTTONS) *v = buttons; }
void hdSetDoublev(HDenum what, const double *v) {
    pthread_mutex_lock(&lock);
    if (what == HD_CURRENT_FORCE) memcpy(pending, v, sizeof pending);
    pthread_mutex_unlock(&lock);
}

static void *servo_loop(void *arg) {
    (void)arg;
    struct timespec ms = {0, 1000000};
    while (running) {
        for (int i = 0; i < MAX_CALLBACKS; i++) {
            HDSchedulerCallback cb = callbacks[i];
            if (cb && cb(user_data[i]) == 0) callbacks[i] = 0; /* HD_CALLBACK_DONE */
        }
        nanosleep(&ms, 0);
    }
    return 0;
}

void hdStartScheduler(void) {
    if (running) return;
    running = 1;
    pthread_create(&scheduler, 0, servo_loop, 0);
}
void hdStopScheduler(void) {
    if (!running) return;
    running = 0;
    pthread_join(scheduler, 0);
}
HDSchedulerHandle hdScheduleAsynchronous(HDSchedulerCallback cb, void *data, HDushort priority) {
    (void)priority;
    for (int i = 0; i < MAX_CALLBACKS; i++)
        if (!callbacks[i]) { user_data[i] = data; callbacks[i] = cb; return (HDSchedulerHandle)i + 1; }
    return 0;
}
#ifndef REDUCED
void hdUnschedule(HDSchedulerHandle handle) {
    if (handle >= 1 && handle <= MAX_CALLBACKS) callbacks[handle - 1] = 0;
}
#endif

/* test hooks */
void stub_set_state(double x_mm, double y_mm, double z_mm, int bits) {
    pthread_mutex_lock(&lock);
    position_mm[0] = x_mm; position_mm[1] = y_mm; position_mm[2] = z_mm; buttons = bits;
    pthread_mutex_unlock(&lock);
}
void stub_applied_force(double *out) {
    pthread_mutex_lock(&lock);
    memcpy(out, applied, sizeof applied);
    pthread_mutex_unlock(&lock);
}
double stub_max_norm(void) { return max_norm; }
long stub_frames(void) { return frames; }
