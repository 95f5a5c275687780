/*
 * C golden test of the TMF C ABI (issue 10): loads each shipped blob, f32 and int8, runs every
 * golden input through tmf_infer and compares the output words bit-for-bit with the expected
 * bits exported by tmf-ffi/examples/export_golden.rs:
 *   - f32 blob + golden-SET.bin: all 24 words against the frozen tier-2 bits (fixtures/tier2);
 *   - int8 blob + golden-SET.int8.bin: the 11 raw head words against tier 3 (fixtures/tier3,
 *     the numpy reference's bits).
 * The golden file's word count (24 or 11) says which precision the blob must load as.
 *
 *   - a pipeline (--pipeline LOCATOR POSE golden-pipeline-fusion.bin): the 512x512 sensor frames
 *     through tmf_pipeline_infer, 73 words per case against the pipeline's frozen tier 2 (the crop
 *     window, its distance and LRF sizing, the locator's 24 words, the pose network's 46);
 *     with an int8 pair and golden-pipeline-fusion.int8.bin (magic TMFPIP8), 41 words per case
 *     against the int8 pipeline's tier 3 (the numpy reference): the window, whether the range
 *     was used, both networks' raw head outputs.
 *
 * usage: golden [BLOB GOLDEN.bin | --pipeline LOCATOR POSE GOLDEN.bin] ...
 * Exits 0 only if every case of every pair matches bit-for-bit and the error checks pass.
 *
 * Everything the library touches is on the heap, sized exactly, so valgrind sees any read or
 * write outside it.
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "tmf.h"

#define WORDS 24      /* tier 2: every word of tmf_estimate */
#define INT8_WORDS 11 /* tier 3: the raw heads, the first 11 words */
#define NAME_BYTES 32
#define PIPELINE_WORDS 73 /* window (3), distance, LRF sizing, locator (24), pose (46) */
#define INT8_PIPELINE_WORDS 41 /* window (3), range used, locator raw heads (11), pose raw heads (26) */

static unsigned failures;
static unsigned passes;

/* A check outside the per-case comparison: counts and reports, never aborts. */
static void check(int ok, const char *what)
{
    if (ok) {
        passes++;
    } else {
        failures++;
        fprintf(stderr, "FAIL: %s\n", what);
    }
}

static const char *status_name(tmf_status s)
{
    const char *n = tmf_status_name(s);
    return n ? n : "(unknown status)";
}

/* A blob in heap memory at a TMF_BLOB_ALIGN boundary: C99 has no aligned allocation, so
 * over-allocate and round the pointer up. */
struct blob {
    unsigned char *raw;
    uint8_t *bytes;
    size_t len;
};

static int read_blob(const char *path, struct blob *b)
{
    FILE *f = fopen(path, "rb");
    long len;
    if (!f) {
        perror(path);
        return 0;
    }
    if (fseek(f, 0, SEEK_END) != 0 || (len = ftell(f)) < 0 || fseek(f, 0, SEEK_SET) != 0) {
        fprintf(stderr, "%s: cannot size\n", path);
        fclose(f);
        return 0;
    }
    b->len = (size_t)len;
    b->raw = malloc(b->len + TMF_BLOB_ALIGN);
    if (!b->raw) {
        fclose(f);
        return 0;
    }
    b->bytes = (uint8_t *)(((uintptr_t)b->raw + TMF_BLOB_ALIGN - 1) & ~(uintptr_t)(TMF_BLOB_ALIGN - 1));
    if (fread(b->bytes, 1, b->len, f) != b->len) {
        fprintf(stderr, "%s: short read\n", path);
        free(b->raw);
        fclose(f);
        return 0;
    }
    fclose(f);
    return 1;
}

static int read_u32(FILE *f, uint32_t *v)
{
    return fread(v, sizeof *v, 1, f) == 1;
}

/* The tier-2 word order (tmf_host::fixtures::bits): raw heads, t, q, dq, pointing error, flags.
 * memcpy gives the float's bits without type-punning. */
static void words(const tmf_estimate *e, uint32_t out[WORDS])
{
    float f[WORDS - 1];
    size_t n = 0, i;
    for (i = 0; i < 3; i++) f[n++] = e->raw_translation[i];
    for (i = 0; i < 4; i++) f[n++] = e->raw_rotation[i];
    for (i = 0; i < 4; i++) f[n++] = e->raw_pointing[i];
    for (i = 0; i < 3; i++) f[n++] = e->translation_m[i];
    for (i = 0; i < 4; i++) f[n++] = e->rotation[i];
    for (i = 0; i < 4; i++) f[n++] = e->pointing[i];
    f[n++] = e->pointing_error_rad;
    memcpy(out, f, sizeof f);
    out[WORDS - 1] = e->flags;
}

/* The crop window's three words, first in both pipeline word orders: x0, y0 (two's complement), side. */
static void window_words(const tmf_pipeline_estimate *e, uint32_t out[3])
{
    int32_t corner[2];
    corner[0] = e->crop_x0;
    corner[1] = e->crop_y0;
    memcpy(out, corner, sizeof corner);
    out[2] = e->crop_side;
}

/* The pipeline tier-2 word order (tests/pipeline.rs without the crop CRCs). */
static void pipeline_words(const tmf_pipeline_estimate *e, uint32_t out[PIPELINE_WORDS])
{
    float pose[44];
    size_t n = 0, i;
    window_words(e, out);
    memcpy(&out[3], &e->crop_distance_m, sizeof(float));
    out[4] = e->range_sized;
    words(&e->locator, &out[5]);
    for (i = 0; i < 22; i++) pose[n++] = e->raw_keypoints[i];
    for (i = 0; i < 4; i++) pose[n++] = e->raw_tie_break[i];
    for (i = 0; i < 3; i++) pose[n++] = e->translation_m[i];
    for (i = 0; i < 4; i++) pose[n++] = e->rotation[i];
    for (i = 0; i < 3; i++) pose[n++] = e->centroid_m[i];
    for (i = 0; i < 4; i++) pose[n++] = e->pointing[i];
    pose[n++] = e->pointing_error_rad;
    pose[n++] = e->rms_px;
    memcpy(&out[5 + WORDS], pose, sizeof pose);
    out[PIPELINE_WORDS - 2] = e->symmetry;
    out[PIPELINE_WORDS - 1] = e->flags;
}

/* The int8 pipeline tier-3 word order (tmf-ffi/examples/export_golden.rs, golden-pipeline-fusion.int8.bin). */
static void int8_pipeline_words(const tmf_pipeline_estimate *e, uint32_t out[INT8_PIPELINE_WORDS])
{
    float raw[37];
    size_t n = 0, i;
    window_words(e, out);
    out[3] = (e->locator.flags & TMF_FLAG_RANGE_USED) ? 1u : 0u;
    for (i = 0; i < 3; i++) raw[n++] = e->locator.raw_translation[i];
    for (i = 0; i < 4; i++) raw[n++] = e->locator.raw_rotation[i];
    for (i = 0; i < 4; i++) raw[n++] = e->locator.raw_pointing[i];
    for (i = 0; i < 22; i++) raw[n++] = e->raw_keypoints[i];
    for (i = 0; i < 4; i++) raw[n++] = e->raw_tie_break[i];
    memcpy(&out[4], raw, sizeof raw);
}

/* The failure paths a flight integrator relies on, from C: a misaligned and a corrupted blob
 * are refused with their codes and leave the loaded model usable. */
static void check_errors(const struct blob *b, tmf_model *model)
{
    tmf_load_detail detail;
    tmf_model_info info;
    uint8_t *copy = malloc(b->len + 2 * TMF_BLOB_ALIGN);
    uint8_t *aligned;
    if (!copy) {
        check(0, "malloc");
        return;
    }
    aligned = (uint8_t *)(((uintptr_t)copy + TMF_BLOB_ALIGN - 1) & ~(uintptr_t)(TMF_BLOB_ALIGN - 1));
    memcpy(aligned + 1, b->bytes, b->len);
    check(tmf_model_load(model, aligned + 1, b->len, &detail) == TMF_ERR_BLOB_UNALIGNED,
          "misaligned blob gives TMF_ERR_BLOB_UNALIGNED");
    memcpy(aligned, b->bytes, b->len);
    aligned[b->len / 2] ^= 0x10; /* one bit in the data section */
    check(tmf_model_load(model, aligned, b->len, &detail) == TMF_ERR_BLOB_CHECKSUM && detail.stored != detail.value,
          "flipped bit gives TMF_ERR_BLOB_CHECKSUM with both CRCs");
    check(tmf_model_load(model, aligned, b->len - 1, NULL) == TMF_ERR_BLOB_TRUNCATED, "truncated blob");
    check(tmf_model_get_info(model, &info) == TMF_OK, "the previously loaded model survives failed loads");
    free(copy);
}

/* Run one GOLDEN.bin against one blob, adding to the pass and failure counts. */
static void run_pair(const char *blob_path, const char *golden_path)
{
    struct blob b;
    tmf_model *model = calloc(1, sizeof *model); /* zeroed: "not loaded" */
    tmf_run_state *state = malloc(sizeof *state); /* not zeroed: tmf_run_state_init below */
    uint8_t *visible = malloc(TMF_PIXELS);
    uint16_t *thermal = malloc(TMF_PIXELS * sizeof *thermal);
    tmf_load_detail detail;
    tmf_model_info info;
    char magic[8];
    uint32_t format, cases, nwords, pixels, c, bad = 0;
    FILE *g = NULL;
    tmf_status s;

    if (!model || !state || !visible || !thermal) {
        fprintf(stderr, "out of memory\n");
        failures++;
        goto out_no_blob;
    }
    if (!read_blob(blob_path, &b)) {
        failures++;
        goto out_no_blob;
    }
    s = tmf_model_load(model, b.bytes, b.len, &detail);
    if (s != TMF_OK) {
        fprintf(stderr, "%s: %s (detail %u, tensor '%s')\n", blob_path, status_name(s), (unsigned)detail.value,
                detail.tensor);
        failures++;
        goto out;
    }
    check(tmf_model_get_info(model, &info) == TMF_OK, "tmf_model_info");
    check(tmf_run_state_init(state) == TMF_OK, "tmf_run_state_init");
    printf("%s: %s %s model, %u tokens, %u parameters\n", blob_path,
           info.modalities == TMF_MODALITIES_FUSION ? "fusion" : "visual",
           info.precision == TMF_PRECISION_INT8 ? "int8" : "f32", (unsigned)info.tokens, (unsigned)info.parameters);

    g = fopen(golden_path, "rb");
    if (!g) {
        perror(golden_path);
        failures++;
        goto out;
    }
    if (fread(magic, 1, sizeof magic, g) != sizeof magic || memcmp(magic, "TMFGOLD", 8) != 0 ||
        !read_u32(g, &format) || format != 1 || !read_u32(g, &cases) || !read_u32(g, &nwords) ||
        (nwords != WORDS && nwords != INT8_WORDS) || !read_u32(g, &pixels) || pixels != TMF_PIXELS) {
        fprintf(stderr, "%s: not a version-1 golden file for this header (or a big-endian host)\n", golden_path);
        failures++;
        goto out;
    }
    /* 24 words: tier 2, an f32 blob; 11 words: tier 3, an int8 blob (detected by tmf_model_load). */
    check(info.precision == (nwords == WORDS ? TMF_PRECISION_F32 : TMF_PRECISION_INT8),
          "the blob loads with the golden file's precision");
    for (c = 0; c < cases; c++) {
        char name[NAME_BYTES + 1] = {0};
        uint32_t expected[WORDS], got[WORDS];
        tmf_frame frame;
        tmf_estimate est;
        int w, first = -1;
        if (fread(name, 1, NAME_BYTES, g) != NAME_BYTES || fread(visible, 1, TMF_PIXELS, g) != TMF_PIXELS ||
            fread(thermal, sizeof *thermal, TMF_PIXELS, g) != TMF_PIXELS ||
            fread(&frame.range_m, sizeof frame.range_m, 1, g) != 1 || !read_u32(g, &frame.range_present) ||
            fread(expected, sizeof expected[0], nwords, g) != nwords) {
            fprintf(stderr, "%s: truncated at case %u\n", golden_path, (unsigned)c);
            bad++;
            break;
        }
        frame.visible = visible;
        frame.thermal = thermal;
        s = tmf_infer(model, state, &frame, &est);
        if (s != TMF_OK) {
            fprintf(stderr, "FAIL %s: tmf_infer returned %s\n", name, status_name(s));
            bad++;
            continue;
        }
        words(&est, got);
        for (w = 0; w < (int)nwords; w++) {
            if (got[w] != expected[w] && first < 0) first = w;
        }
        if (first >= 0) {
            fprintf(stderr, "FAIL %s: word %d is 0x%08lx, frozen 0x%08lx\n", name, first, (unsigned long)got[first],
                    (unsigned long)expected[first]);
            bad++;
        } else {
            printf("  ok %-24s t = (%+.4f, %+.4f, %+.4f) m  flags 0x%02lx\n", name, est.translation_m[0],
                   est.translation_m[1], est.translation_m[2], (unsigned long)est.flags);
        }
    }
    printf("%s: %u/%u cases match tier %d bit-for-bit\n", golden_path, (unsigned)(cases - bad), (unsigned)cases,
           nwords == WORDS ? 2 : 3);
    passes += cases - bad;
    failures += bad;
    check_errors(&b, model);
out:
    if (g) fclose(g);
    free(b.raw);
out_no_blob:
    free(thermal);
    free(visible);
    free(state);
    free(model);
}

/* One pipeline golden file through a locator + pose blob pair; the pair errors from C. */
static void run_pipeline(const char *locator_path, const char *pose_path, const char *golden_path)
{
    struct blob loc, pose;
    tmf_pipeline *p = calloc(1, sizeof *p); /* zeroed: "not loaded" */
    tmf_pipeline_state *state = malloc(sizeof *state); /* not zeroed: tmf_pipeline_state_init below */
    uint8_t *visible = malloc(TMF_SENSOR_PIXELS);
    uint16_t *thermal = malloc(TMF_SENSOR_PIXELS * sizeof *thermal);
    tmf_pipeline_load_detail detail;
    char magic[8];
    uint32_t format, cases, nwords, pixels, c, bad = 0, want_words;
    FILE *g = NULL;
    tmf_status s;
    int have_loc = 0, have_pose = 0, int8 = 0;

    if (!p || !state || !visible || !thermal) {
        fprintf(stderr, "out of memory\n");
        failures++;
        goto out;
    }
    have_loc = read_blob(locator_path, &loc);
    have_pose = have_loc && read_blob(pose_path, &pose);
    if (!have_pose) {
        failures++;
        goto out;
    }
    /* A crop blob as the locator: refused, naming the blob; the storage stays "not loaded". */
    s = tmf_pipeline_load(p, pose.bytes, pose.len, pose.bytes, pose.len, &detail);
    check(s == TMF_ERR_BLOB_WRONG_STAGE && detail.blob == 1, "a crop blob as the locator gives TMF_ERR_BLOB_WRONG_STAGE, blob 1");
    s = tmf_pipeline_load(p, loc.bytes, loc.len, pose.bytes, pose.len, &detail);
    if (s != TMF_OK) {
        fprintf(stderr, "%s + %s: %s (blob %u)\n", locator_path, pose_path, status_name(s), (unsigned)detail.blob);
        failures++;
        goto out;
    }
    check(tmf_pipeline_state_init(state) == TMF_OK, "tmf_pipeline_state_init");
    g = fopen(golden_path, "rb");
    if (!g) {
        perror(golden_path);
        failures++;
        goto out;
    }
    if (fread(magic, 1, sizeof magic, g) == sizeof magic) int8 = memcmp(magic, "TMFPIP8", 8) == 0;
    want_words = int8 ? INT8_PIPELINE_WORDS : PIPELINE_WORDS;
    if ((!int8 && memcmp(magic, "TMFPIPE", 8) != 0) ||
        !read_u32(g, &format) || format != 1 || !read_u32(g, &cases) || !read_u32(g, &nwords) ||
        nwords != want_words || !read_u32(g, &pixels) || pixels != TMF_SENSOR_PIXELS) {
        fprintf(stderr, "%s: not a version-1 pipeline golden file for this header\n", golden_path);
        failures++;
        goto out;
    }
    for (c = 0; c < cases; c++) {
        char name[NAME_BYTES + 1] = {0};
        uint32_t expected[PIPELINE_WORDS], got[PIPELINE_WORDS];
        tmf_sensor_frame frame;
        tmf_pipeline_estimate est;
        int w, first = -1;
        if (fread(name, 1, NAME_BYTES, g) != NAME_BYTES || fread(visible, 1, TMF_SENSOR_PIXELS, g) != TMF_SENSOR_PIXELS ||
            fread(thermal, sizeof *thermal, TMF_SENSOR_PIXELS, g) != TMF_SENSOR_PIXELS ||
            fread(&frame.range_m, sizeof frame.range_m, 1, g) != 1 || !read_u32(g, &frame.range_present) ||
            fread(expected, sizeof expected[0], want_words, g) != want_words) {
            fprintf(stderr, "%s: truncated at case %u\n", golden_path, (unsigned)c);
            bad++;
            break;
        }
        frame.visible = visible;
        frame.thermal = thermal;
        s = tmf_pipeline_infer(p, state, &frame, &est);
        if (s != TMF_OK) {
            fprintf(stderr, "FAIL %s: tmf_pipeline_infer returned %s\n", name, status_name(s));
            bad++;
            continue;
        }
        if (int8)
            int8_pipeline_words(&est, got);
        else
            pipeline_words(&est, got);
        for (w = 0; w < (int)want_words; w++) {
            if (got[w] != expected[w] && first < 0) first = w;
        }
        if (first >= 0) {
            fprintf(stderr, "FAIL %s: pipeline word %d is 0x%08lx, expected 0x%08lx\n", name, first,
                    (unsigned long)got[first], (unsigned long)expected[first]);
            bad++;
        } else {
            printf("  ok %-24s crop (%ld, %ld) side %lu%s  t = (%+.4f, %+.4f, %+.4f) m\n", name, (long)est.crop_x0,
                   (long)est.crop_y0, (unsigned long)est.crop_side, est.range_sized ? " (LRF)" : "",
                   est.translation_m[0], est.translation_m[1], est.translation_m[2]);
        }
    }
    printf("%s: %u/%u cases match the %s bit-for-bit\n", golden_path, (unsigned)(cases - bad),
           (unsigned)cases, int8 ? "int8 pipeline's tier 3 (numpy)" : "pipeline's tier 2");
    passes += cases - bad;
    failures += bad;
    /* A failed load leaves the loaded pipeline usable. */
    s = tmf_pipeline_load(p, loc.bytes, loc.len - 1, pose.bytes, pose.len, &detail);
    check(s == TMF_ERR_BLOB_TRUNCATED && detail.blob == 1, "a truncated locator gives TMF_ERR_BLOB_TRUNCATED, blob 1");
    check(tmf_pipeline_unload(p) == TMF_OK, "tmf_pipeline_unload");
out:
    if (g) fclose(g);
    if (have_pose) free(pose.raw);
    if (have_loc) free(loc.raw);
    free(thermal);
    free(visible);
    free(state);
    free(p);
}

/* The tracking filter from C: a steady hold at 9 m, one frame in five without a range, then the
 * errors a flight caller can make. */
static void run_tracker(void)
{
    static tmf_tracker tracker; /* zero-initialised: recognised as not initialised */
    tmf_track_config config;
    tmf_track_input in;
    tmf_track_estimate out;
    uint64_t k;
    int all_tracking = 1;
    memset(&in, 0, sizeof in);
    check(tmf_tracker_step(&tracker, &in, &out) == TMF_ERR_NOT_LOADED, "a zeroed tracker is not initialised");
    check(tmf_track_config_default(&config) == TMF_OK && config.correlation_frames >= 1.0f, "tmf_track_config_default");
    check(tmf_tracker_init(&tracker, &config) == TMF_OK, "tmf_tracker_init");
    for (k = 0; k < 30; k++) {
        in.timestamp_us = k * 1000000u;
        in.pose_present = 1;
        in.rotation[0] = 1.0f;
        in.translation_m[0] = 0.1f;
        in.translation_m[2] = 9.0f;
        in.range_sized = 1;
        in.range_present = (k % 5) != 4;
        in.range_m = 8.97f;
        all_tracking &= tmf_tracker_step(&tracker, &in, &out) == TMF_OK && out.health == TMF_TRACK_TRACKING;
    }
    check(all_tracking, "30 steps track");
    printf("tracker after 30 s: z %.3f m, position sigma %.3f m\n", out.translation_m[2], out.position_sigma_m);
    /* Consistent poses and ranges (|c| - 0.20 m = 8.97 m): the state sits on them; its sigma stays
     * above one frame's because 30 frames weigh as about one (correlation_frames = 30). */
    check(out.position_sigma_m > 0.0f && out.position_sigma_m < 0.5f && out.translation_m[2] > 8.95f && out.translation_m[2] < 9.05f,
          "the tracked position settles on 9 m");
    check(tmf_tracker_step(&tracker, &in, &out) == TMF_ERR_TIME_NOT_INCREASING, "a repeated timestamp is refused");
    in.timestamp_us += 1000000u;
    in.range_present = 2;
    check(tmf_tracker_step(&tracker, &in, &out) == TMF_ERR_BAD_RANGE_FLAG, "a range flag of 2 is refused");
    config.correlation_frames = 0.0f;
    check(tmf_tracker_init(&tracker, &config) == TMF_ERR_TRACK_CONFIG, "a bad constant is TMF_ERR_TRACK_CONFIG");
}

int main(int argc, char **argv)
{
    int i;
    if (argc < 3) {
        fprintf(stderr, "usage: %s [BLOB GOLDEN.bin | --pipeline LOCATOR POSE GOLDEN.bin] ...\n", argv[0]);
        return 2;
    }
    printf("libtmf_ffi %s, ABI %u\n", tmf_version(), (unsigned)tmf_abi_version());
    check(tmf_abi_version() == TMF_ABI_VERSION, "library ABI matches tmf.h");
    check(tmf_status_name(TMF_ERR_BLOB_CHECKSUM) && strcmp(tmf_status_name(TMF_ERR_BLOB_CHECKSUM), "TMF_ERR_BLOB_CHECKSUM") == 0,
          "tmf_status_name");
    check(sizeof(tmf_run_state) == TMF_RUN_STATE_BYTES && sizeof(tmf_model) == TMF_MODEL_BYTES, "storage sizes");
    check(sizeof(tmf_pipeline_state) == TMF_PIPELINE_STATE_BYTES && sizeof(tmf_pipeline) == TMF_PIPELINE_BYTES,
          "pipeline storage sizes");
    check(sizeof(tmf_tracker) == TMF_TRACKER_BYTES, "tracker storage size");
    run_tracker();
    for (i = 1; i < argc;) {
        if (strcmp(argv[i], "--pipeline") == 0 && i + 3 < argc) {
            run_pipeline(argv[i + 1], argv[i + 2], argv[i + 3]);
            i += 4;
        } else if (strcmp(argv[i], "--pipeline") != 0 && i + 1 < argc) {
            run_pair(argv[i], argv[i + 1]);
            i += 2;
        } else {
            fprintf(stderr, "usage: %s [BLOB GOLDEN.bin | --pipeline LOCATOR POSE GOLDEN.bin] ...\n", argv[0]);
            return 2;
        }
    }
    printf("%u passed, %u failed\n", passes, failures);
    return failures == 0 ? 0 : 1;
}
