/* The fmi2CallbackLogger of the capsimo FMU importer.
 *
 * FMI's logger is C-variadic (printf-style), and stable Rust cannot define a
 * variadic function, so this shim formats the message with vsnprintf and hands
 * the finished text to capsimo_fmi_log_message (defined in Rust, ffi.rs).
 */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>

void capsimo_fmi_log_message(void *env, const char *instance, int status, const char *category, const char *message);

void capsimo_fmi_logger(void *env, const char *instance, int status, const char *category, const char *fmt, ...) {
    char small[1024];
    va_list ap;
    int n;
    if (fmt == NULL) {
        capsimo_fmi_log_message(env, instance, status, category, "");
        return;
    }
    va_start(ap, fmt);
    n = vsnprintf(small, sizeof small, fmt, ap);
    va_end(ap);
    if (n < 0) {
        capsimo_fmi_log_message(env, instance, status, category, fmt);
        return;
    }
    if ((size_t)n < sizeof small) {
        capsimo_fmi_log_message(env, instance, status, category, small);
        return;
    }
    /* Too long for the stack buffer: format again into one of the right size. */
    {
        char *big = (char *)malloc((size_t)n + 1);
        if (big == NULL) {
            capsimo_fmi_log_message(env, instance, status, category, small);
            return;
        }
        va_start(ap, fmt);
        vsnprintf(big, (size_t)n + 1, fmt, ap);
        va_end(ap);
        capsimo_fmi_log_message(env, instance, status, category, big);
        free(big);
    }
}

/* The memory callbacks FMI 2.0 requires; plain C calloc/free. */
void *capsimo_fmi_calloc(size_t n, size_t size) { return calloc(n, size); }
void capsimo_fmi_free(void *p) { free(p); }
