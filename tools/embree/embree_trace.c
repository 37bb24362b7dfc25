// Embree 3 on viewmap's own rays (benches/tracer_rays.rs writes them):
// closest hits of the primary rays, then any-hits of the shadow rays, as
// single rays (rtcIntersect1 / rtcOccluded1) or as coherent 16-ray packets
// (rtcIntersect16 / rtcOccluded16, one 4x4 tile per packet), OpenMP over
// chunks of tiles. Not part of the build; tools/embree/compare.sh runs it.
//
//   cc -O3 -march=native -fopenmp embree_trace.c -lembree3 -o embree_trace
//   ./embree_trace DIR single|packet16 [REPS]
#include <embree3/rtcore.h>
#include <math.h>
#include <omp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

static float *read_f32(const char *dir, const char *name, size_t *count) {
    char path[4096];
    snprintf(path, sizeof path, "%s/%s", dir, name);
    FILE *f = fopen(path, "rb");
    if (!f) { fprintf(stderr, "%s: cannot open\n", path); exit(2); }
    fseek(f, 0, SEEK_END);
    long bytes = ftell(f);
    fseek(f, 0, SEEK_SET);
    float *data = aligned_alloc(64, ((size_t)bytes + 63) / 64 * 64);
    if (fread(data, 1, (size_t)bytes, f) != (size_t)bytes) { fprintf(stderr, "%s: short read\n", path); exit(2); }
    fclose(f);
    *count = (size_t)bytes / sizeof(float);
    return data;
}

static double now_ms(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec * 1e3 + t.tv_nsec / 1e6;
}

static void set_ray16(struct RTCRay16 *r, const float *rays, size_t first, size_t n, int *valid) {
    for (int k = 0; k < 16; k++) {
        size_t i = first + (size_t)k;
        valid[k] = i < n ? -1 : 0;
        const float *p = rays + 6 * (i < n ? i : first);
        r->org_x[k] = p[0]; r->org_y[k] = p[1]; r->org_z[k] = p[2];
        r->dir_x[k] = p[3]; r->dir_y[k] = p[4]; r->dir_z[k] = p[5];
        r->tnear[k] = 0.0f; r->tfar[k] = INFINITY; r->time[k] = 0.0f;
        r->mask[k] = 0xffffffffu; r->id[k] = 0; r->flags[k] = 0;
    }
}

int main(int argc, char **argv) {
    if (argc < 3) { fprintf(stderr, "usage: %s DIR single|packet16 [REPS]\n", argv[0]); return 2; }
    const char *dir = argv[1];
    int packets = strcmp(argv[2], "packet16") == 0;
    int reps = argc > 3 ? atoi(argv[3]) : 5;
    size_t nv, np, ns;
    float *verts = read_f32(dir, "triangles.f32", &nv);
    float *primary = read_f32(dir, "primary.f32", &np);
    float *shadow = read_f32(dir, "shadow.f32", &ns);
    size_t ntris = nv / 9;
    np /= 6;
    ns /= 6;

    RTCDevice device = rtcNewDevice(NULL);
    RTCScene scene = rtcNewScene(device);
    RTCGeometry geom = rtcNewGeometry(device, RTC_GEOMETRY_TYPE_TRIANGLE);
    float *vb = rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 3 * sizeof(float), 3 * ntris);
    unsigned *ib = rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 3 * sizeof(unsigned), ntris);
    memcpy(vb, verts, 9 * ntris * sizeof(float));
    for (size_t i = 0; i < 3 * ntris; i++) ib[i] = (unsigned)i;
    rtcCommitGeometry(geom);
    rtcAttachGeometry(scene, geom);
    rtcReleaseGeometry(geom);
    double b0 = now_ms();
    rtcCommitScene(scene);
    double build_ms = now_ms() - b0;

    double best_p = INFINITY, best_s = INFINITY;
    long hits = 0, blocked = 0;
    for (int rep = 0; rep < reps; rep++) {
        long h = 0, b = 0;
        double t0 = now_ms();
        #pragma omp parallel for schedule(dynamic, 16) reduction(+ : h)
        for (size_t first = 0; first < np; first += 16) {
            struct RTCIntersectContext ctx;
            rtcInitIntersectContext(&ctx);
            if (packets) {
                ctx.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
                struct RTCRayHit16 rh __attribute__((aligned(64)));
                int valid[16] __attribute__((aligned(64)));
                set_ray16(&rh.ray, primary, first, np, valid);
                for (int k = 0; k < 16; k++) rh.hit.geomID[k] = RTC_INVALID_GEOMETRY_ID;
                rtcIntersect16(valid, scene, &ctx, &rh);
                for (int k = 0; k < 16; k++) h += valid[k] && rh.hit.geomID[k] != RTC_INVALID_GEOMETRY_ID;
            } else {
                for (size_t i = first; i < first + 16 && i < np; i++) {
                    const float *p = primary + 6 * i;
                    struct RTCRayHit rh;
                    rh.ray.org_x = p[0]; rh.ray.org_y = p[1]; rh.ray.org_z = p[2];
                    rh.ray.dir_x = p[3]; rh.ray.dir_y = p[4]; rh.ray.dir_z = p[5];
                    rh.ray.tnear = 0.0f; rh.ray.tfar = INFINITY; rh.ray.time = 0.0f;
                    rh.ray.mask = 0xffffffffu; rh.ray.id = 0; rh.ray.flags = 0;
                    rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
                    rtcIntersect1(scene, &ctx, &rh);
                    h += rh.hit.geomID != RTC_INVALID_GEOMETRY_ID;
                }
            }
        }
        double t1 = now_ms();
        #pragma omp parallel for schedule(dynamic, 16) reduction(+ : b)
        for (size_t first = 0; first < ns; first += 16) {
            struct RTCIntersectContext ctx;
            rtcInitIntersectContext(&ctx);
            if (packets) {
                ctx.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
                struct RTCRay16 r __attribute__((aligned(64)));
                int valid[16] __attribute__((aligned(64)));
                set_ray16(&r, shadow, first, ns, valid);
                rtcOccluded16(valid, scene, &ctx, &r);
                for (int k = 0; k < 16; k++) b += valid[k] && r.tfar[k] == -INFINITY;
            } else {
                for (size_t i = first; i < first + 16 && i < ns; i++) {
                    const float *p = shadow + 6 * i;
                    struct RTCRay r;
                    r.org_x = p[0]; r.org_y = p[1]; r.org_z = p[2];
                    r.dir_x = p[3]; r.dir_y = p[4]; r.dir_z = p[5];
                    r.tnear = 0.0f; r.tfar = INFINITY; r.time = 0.0f;
                    r.mask = 0xffffffffu; r.id = 0; r.flags = 0;
                    rtcOccluded1(scene, &ctx, &r);
                    b += r.tfar == -INFINITY;
                }
            }
        }
        double t2 = now_ms();
        if ((t1 - t0) + (t2 - t1) < best_p + best_s) { best_p = t1 - t0; best_s = t2 - t1; }
        hits = h;
        blocked = b;
    }
    printf("embree %s: primary %.1f ms + shadow %.1f ms = %.1f ms, %.1f M rays/s (%ld hits, %ld occluded, %d threads, build %.1f ms, %zu triangles)\n",
           packets ? "packet16" : "single", best_p, best_s, best_p + best_s, (np + ns) / (best_p + best_s) / 1e3, hits, blocked,
           omp_get_max_threads(), build_ms, ntris);
    rtcReleaseScene(scene);
    rtcReleaseDevice(device);
    return 0;
}
