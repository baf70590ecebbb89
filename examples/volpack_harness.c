/*
 * volpack_harness.c -- time VolPack on brainsmall.den, classified and lit exactly as VolPack's example.
 *
 * Build:  cc -O2 -o volpack_harness volpack_harness.c -lvolpack -lm
 * Run:    ./volpack_harness [-i brainsmall.den] [-u 256x256x168] [-n 72] [-F 0] [-s 256,512,1024] [-c rgb|gray]
 *                           [-o out/prefix] [-f frame] [-W upsampled.raw] [-q]
 *
 * Used by examples/benchmark_volpack.py, which compiles it when volpack.h and libvolpack are present.
 *
 * What it does (VolPack's examples/{makevolume,classifyvolume,rendervolume}.c in one program):
 *   - loads the 8-bit volume (128x128x84, x fastest, after a 62-byte header), optionally upsamples it
 *     trilinearly (see upsample() for the exact convention) and can write the voxels it renders to a raw
 *     file, so that another renderer is fed the very same bytes;
 *   - vpVolumeNormals: central-difference gradients (magnitude for classification, truncated to an integer;
 *     13-bit encoded normal for shading; both zero on the volume's boundary voxels) -- timed as "normals";
 *   - vpClassifyVolume: density ramp (0->0, 24->1, 255->1) times gradient-magnitude ramp (0->0, 5->0,
 *     20->1, 221->1), VP_MIN_VOXEL_OPACITY 0.05, opacity stored in 8 bits; builds the run-length encoded
 *     classified volume for all three principal axes -- timed as "classify"; then the same from the scalars
 *     in one call, vpClassifyScalars (as examples/classifyvolume -rawdata) -- timed as "classify_scalars";
 *   - renders with vpRenderClassifiedVolume: rotate 130 deg about Y then -15 deg about X (VP_CONCAT_LEFT),
 *     parallel projection of the unit cube (vpWindow(-0.5, 0.5, ...)), then 5 degrees more about Y per frame;
 *     one white light, direction (0.3, 0.3, 1); material ambient 0.18, diffuse 0.35, specular 0.39,
 *     shininess 10; VP_MAX_RAY_OPACITY 0.95. vpShadeTable runs every frame (the light is fixed relative to
 *     the viewer while the volume turns) and is part of the frame time, as in the example;
 *   - depth cueing, which the example enables (front 1.4, density 1.5), is OFF unless -q is given: the
 *     renderer we compare against has none.
 *
 * VolPack 1.0b3 is single-threaded: it has no thread API and the library links only libc and libm.
 *
 * Output: one JSON object per line on stdout (type "info", "classify", "render", "frame"); errors go to
 * stderr with a non-zero exit status.
 *
 * Image layout (vp_view.c, vp_warp*.c): image[height][scan_bytes], scanline 0 first. Pixel (x, y) samples
 * eye-space NDC (2x/w - 1, 2y/h - 1) -- pixel corners, no half-pixel offset -- so eye +y runs down the image
 * when scanline 0 is shown at the top, as the example's PGM writer does. The viewer is on the eye's -z side
 * (depth = 0.5 - z_eye; depth 1 is the front for depth cueing and the slice order). Colour is premultiplied
 * by opacity, 0..255 per channel, truncated; alpha 0..255. The images written with -o keep that layout,
 * scanline 0 first (PAM, TUPLTYPE RGB_ALPHA or GRAYSCALE_ALPHA).
 */

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <volpack.h>

#define DEFAULT_FILE "/work/shared/data/brainsmall.den"
#define DEN_HEADER 62
#define DEN_X 128
#define DEN_Y 128
#define DEN_Z 84
#define MAX_SIZES 8

typedef struct {  /* one raw voxel, as in VolPack's examples/volume.h */
    short normal;            /* encoded surface normal (VP_NORM_MAX) */
    unsigned char density;   /* the 8-bit scalar */
    unsigned char gradient;  /* gradient magnitude (VP_GRAD_MAX) */
} RawVoxel;

#define NORMAL_FIELD 0
#define DENSITY_FIELD 1
#define GRADIENT_FIELD 2
#define DENSITY_PARAM 0
#define GRADIENT_PARAM 1

static int DensityRampX[] = {0, 24, 255};
static float DensityRampY[] = {0.0f, 1.0f, 1.0f};
static int GradientRampX[] = {0, 5, 20, 221};
static float GradientRampY[] = {0.0f, 0.0f, 1.0f, 1.0f};

static double now_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec * 1e3 + ts.tv_nsec * 1e-6;
}

static int compare_doubles(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static void die(const char *what, vpContext *vpc)
{
    if (vpc != NULL)
        fprintf(stderr, "volpack_harness: %s: VolPack error: %s\n", what, vpGetErrorString(vpGetError(vpc)));
    else
        fprintf(stderr, "volpack_harness: %s\n", what);
    exit(1);
}

#define CHECK(call, what) do { if ((call) != VP_OK) die(what, vpc); } while (0)

/* Trilinear resampling, pixel-centre convention: destination voxel d samples source coordinate
 * (d + 0.5) * n_src / n_dst - 0.5, clamped to [0, n_src - 1], so both grids cover the same box. For an
 * exact 2x upsampling the weights are 0.75/0.25. Values are rounded to the nearest integer. */
static void axis_weights(int n_src, int n_dst, int *i0, int *i1, float *w1)
{
    for (int d = 0; d < n_dst; d++) {
        double s = (d + 0.5) * (double)n_src / n_dst - 0.5;
        if (s < 0) s = 0;
        if (s > n_src - 1) s = n_src - 1;
        int a = (int)floor(s);
        int b = a + 1 < n_src ? a + 1 : a;
        i0[d] = a;
        i1[d] = b;
        w1[d] = (float)(s - a);
    }
}

static unsigned char *upsample(const unsigned char *src, int sx, int sy, int sz, int dx, int dy, int dz)
{
    unsigned char *dst = malloc((size_t)dx * dy * dz);
    int *xi0 = malloc(sizeof(int) * dx), *xi1 = malloc(sizeof(int) * dx);
    int *yi0 = malloc(sizeof(int) * dy), *yi1 = malloc(sizeof(int) * dy);
    int *zi0 = malloc(sizeof(int) * dz), *zi1 = malloc(sizeof(int) * dz);
    float *xw = malloc(sizeof(float) * dx), *yw = malloc(sizeof(float) * dy);
    float *zw = malloc(sizeof(float) * dz);
    if (!dst || !xi0 || !xi1 || !yi0 || !yi1 || !zi0 || !zi1 || !xw || !yw || !zw)
        die("out of memory (upsample)", NULL);
    axis_weights(sx, dx, xi0, xi1, xw);
    axis_weights(sy, dy, yi0, yi1, yw);
    axis_weights(sz, dz, zi0, zi1, zw);
    size_t sxy = (size_t)sx * sy;
    for (int z = 0; z < dz; z++) {
        const unsigned char *p0 = src + zi0[z] * sxy, *p1 = src + zi1[z] * sxy;
        for (int y = 0; y < dy; y++) {
            const unsigned char *r00 = p0 + (size_t)yi0[y] * sx, *r01 = p0 + (size_t)yi1[y] * sx;
            const unsigned char *r10 = p1 + (size_t)yi0[y] * sx, *r11 = p1 + (size_t)yi1[y] * sx;
            unsigned char *out = dst + ((size_t)z * dy + y) * dx;
            for (int x = 0; x < dx; x++) {
                int a = xi0[x], b = xi1[x];
                float fx = xw[x], fy = yw[y], fz = zw[z];
                float c00 = r00[a] + fx * (r00[b] - r00[a]);
                float c01 = r01[a] + fx * (r01[b] - r01[a]);
                float c10 = r10[a] + fx * (r10[b] - r10[a]);
                float c11 = r11[a] + fx * (r11[b] - r11[a]);
                float c0 = c00 + fy * (c01 - c00), c1 = c10 + fy * (c11 - c10);
                float v = c0 + fz * (c1 - c0);
                out[x] = (unsigned char)(v + 0.5f);
            }
        }
    }
    free(xi0); free(xi1); free(yi0); free(yi1); free(zi0); free(zi1); free(xw); free(yw); free(zw);
    return dst;
}

/* Write a VolPack image as a PAM file, scanline 0 first. */
static void write_pam(const char *path, const unsigned char *img, int w, int h, int channels)
{
    FILE *fp = fopen(path, "wb");
    if (fp == NULL) {
        fprintf(stderr, "volpack_harness: cannot write %s: %s\n", path, strerror(errno));
        exit(1);
    }
    fprintf(fp, "P7\nWIDTH %d\nHEIGHT %d\nDEPTH %d\nMAXVAL 255\nTUPLTYPE %s\nENDHDR\n", w, h, channels,
            channels == 4 ? "RGB_ALPHA" : "GRAYSCALE_ALPHA");
    fwrite(img, 1, (size_t)w * h * channels, fp);
    fclose(fp);
}

static void print_matrix(const char *name, vpMatrix4 m)
{
    printf("\"%s\":[", name);
    for (int r = 0; r < 4; r++)
        for (int c = 0; c < 4; c++)
            printf("%s%.17g", (r || c) ? "," : "", m[r][c]);
    printf("]");
}

static void usage(const char *argv0)
{
    fprintf(stderr,
            "usage: %s [-i file.den] [-u XxYxZ] [-n frames] [-F first] [-s sizes] [-c rgb|gray] [-o prefix] [-f frame]\n"
            "          [-W raw_out] [-q]\n"
            "  -i  input .den (62-byte header, 128x128x84 uint8, x fastest); default " DEFAULT_FILE "\n"
            "  -u  upsample trilinearly to XxYxZ voxels before classification (e.g. 256x256x168)\n"
            "  -n  frames per image size (default 72; 5 degrees apart)\n"
            "  -F  number of the first frame (default 0): the view starts 5 * first degrees on\n"
            "  -s  comma-separated square image sizes (default 256,512,1024)\n"
            "  -c  rgb (3 colour channels, VP_RGBA image; default) or gray (1 channel, VP_LUMINANCEA)\n"
            "  -o  write frame -f of each size to <prefix>_<size>.pam (top row first)\n"
            "  -f  frame number to write (default 0)\n"
            "  -W  write the voxels that are rendered (after -u) to this raw file (uint8, x fastest)\n"
            "  -q  enable the example's depth cueing (front 1.4, density 1.5); off by default\n",
            argv0);
    exit(2);
}

int main(int argc, char **argv)
{
    const char *path = DEFAULT_FILE, *prefix = NULL, *raw_out = NULL;
    int ux = 0, uy = 0, uz = 0, frames = 72, first = 0, save_frame = 0, depth_cue = 0, channels = 3;
    int sizes[MAX_SIZES] = {256, 512, 1024}, nsizes = 3;

    for (int a = 1; a < argc; a++) {
        const char *opt = argv[a];
        if (opt[0] != '-' || opt[1] == '\0' || opt[2] != '\0') usage(argv[0]);
        if (opt[1] == 'q') { depth_cue = 1; continue; }
        if (a + 1 >= argc) usage(argv[0]);
        const char *val = argv[++a];
        switch (opt[1]) {
        case 'i': path = val; break;
        case 'o': prefix = val; break;
        case 'W': raw_out = val; break;
        case 'n': frames = atoi(val); break;
        case 'F': first = atoi(val); break;
        case 'f': save_frame = atoi(val); break;
        case 'u':
            if (sscanf(val, "%dx%dx%d", &ux, &uy, &uz) != 3 || ux < 2 || uy < 2 || uz < 2) usage(argv[0]);
            break;
        case 'c':
            if (!strcmp(val, "rgb")) channels = 3;
            else if (!strcmp(val, "gray")) channels = 1;
            else usage(argv[0]);
            break;
        case 's': {
            char buf[256];
            strncpy(buf, val, sizeof(buf) - 1);
            buf[sizeof(buf) - 1] = '\0';
            nsizes = 0;
            for (char *tok = strtok(buf, ","); tok && nsizes < MAX_SIZES; tok = strtok(NULL, ",")) {
                sizes[nsizes] = atoi(tok);
                if (sizes[nsizes] < 8 || sizes[nsizes] > 8192) usage(argv[0]);
                nsizes++;
            }
            if (nsizes == 0) usage(argv[0]);
            break;
        }
        default: usage(argv[0]);
        }
    }
    if (frames < 1) usage(argv[0]);

    /* load the scalars (the last 128*128*84 bytes after the 62-byte header) */
    size_t n_den = (size_t)DEN_X * DEN_Y * DEN_Z;
    unsigned char *density = malloc(n_den);
    if (density == NULL) die("out of memory", NULL);
    FILE *fp = fopen(path, "rb");
    if (fp == NULL) {
        fprintf(stderr, "volpack_harness: cannot open %s: %s\n", path, strerror(errno));
        return 1;
    }
    if (fseek(fp, DEN_HEADER, SEEK_SET) != 0 || fread(density, 1, n_den, fp) != n_den) {
        fprintf(stderr, "volpack_harness: %s is not a 128x128x84 .den file (short read)\n", path);
        return 1;
    }
    fclose(fp);

    int xlen = DEN_X, ylen = DEN_Y, zlen = DEN_Z;
    double t0 = now_ms();
    if (ux) {
        unsigned char *up = upsample(density, DEN_X, DEN_Y, DEN_Z, ux, uy, uz);
        free(density);
        density = up;
        xlen = ux; ylen = uy; zlen = uz;
    }
    double upsample_ms = now_ms() - t0;
    size_t nvox = (size_t)xlen * ylen * zlen;
    if (raw_out != NULL) {
        FILE *rf = fopen(raw_out, "wb");
        if (rf == NULL || fwrite(density, 1, nvox, rf) != nvox || fclose(rf) != 0) {
            fprintf(stderr, "volpack_harness: cannot write %s\n", raw_out);
            return 1;
        }
    }
    printf("{\"type\":\"info\",\"volpack_h_version\":\"%d.%d\",\"threads\":1,\"dims\":[%d,%d,%d],"
           "\"upsample\":\"%s\",\"upsample_ms\":%.3f,\"color\":\"%s\",\"depth_cue\":%s,\"frames\":%d}\n",
           VP_MAJOR_VERSION, VP_MINOR_VERSION, xlen, ylen, zlen, ux ? "trilinear" : "none", upsample_ms,
           channels == 3 ? "rgb" : "gray", depth_cue ? "true" : "false", frames);
    fflush(stdout);

    /* describe the raw volume (examples/makevolume.c) */
    vpContext *vpc = vpCreateContext();
    RawVoxel *dummy = NULL;
    size_t raw_size = nvox * sizeof(RawVoxel);
    RawVoxel *raw = malloc(raw_size);
    if (raw == NULL) die("out of memory (raw voxels)", NULL);
    CHECK(vpSetVolumeSize(vpc, xlen, ylen, zlen), "vpSetVolumeSize");
    CHECK(vpSetVoxelSize(vpc, sizeof(RawVoxel), 3, 2, 2), "vpSetVoxelSize");
    CHECK(vpSetVoxelField(vpc, NORMAL_FIELD, sizeof(short), vpFieldOffset(dummy, normal), VP_NORM_MAX),
          "vpSetVoxelField(normal)");
    CHECK(vpSetVoxelField(vpc, DENSITY_FIELD, 1, vpFieldOffset(dummy, density), 255),
          "vpSetVoxelField(density)");
    CHECK(vpSetVoxelField(vpc, GRADIENT_FIELD, 1, vpFieldOffset(dummy, gradient), VP_GRAD_MAX),
          "vpSetVoxelField(gradient)");
    CHECK(vpSetRawVoxels(vpc, raw, (int)raw_size, sizeof(RawVoxel), xlen * sizeof(RawVoxel),
                         (size_t)xlen * ylen * sizeof(RawVoxel)), "vpSetRawVoxels");

    t0 = now_ms();
    CHECK(vpVolumeNormals(vpc, density, (int)nvox, DENSITY_FIELD, GRADIENT_FIELD, NORMAL_FIELD),
          "vpVolumeNormals");
    double normals_ms = now_ms() - t0;

    /* classification (examples/classifyvolume.c) */
    static float density_ramp[256], gradient_ramp[VP_GRAD_MAX + 1];
    vpRamp(density_ramp, sizeof(float), 3, DensityRampX, DensityRampY);
    vpRamp(gradient_ramp, sizeof(float), 4, GradientRampX, GradientRampY);
    CHECK(vpSetClassifierTable(vpc, DENSITY_PARAM, DENSITY_FIELD, density_ramp, sizeof(density_ramp)),
          "vpSetClassifierTable(density)");
    CHECK(vpSetClassifierTable(vpc, GRADIENT_PARAM, GRADIENT_FIELD, gradient_ramp, sizeof(gradient_ramp)),
          "vpSetClassifierTable(gradient)");
    CHECK(vpSetd(vpc, VP_MIN_VOXEL_OPACITY, 0.05), "VP_MIN_VOXEL_OPACITY");
    t0 = now_ms();
    CHECK(vpClassifyVolume(vpc), "vpClassifyVolume");
    double classify_ms = now_ms() - t0;
    /* the same again in one call from the scalars (what classifyvolume -rawdata does) */
    CHECK(vpDestroyClassifiedVolume(vpc), "vpDestroyClassifiedVolume");
    t0 = now_ms();
    CHECK(vpClassifyScalars(vpc, density, (int)nvox, DENSITY_FIELD, GRADIENT_FIELD, NORMAL_FIELD),
          "vpClassifyScalars");
    double classify_scalars_ms = now_ms() - t0;
    int xsize = 0, ysize = 0, zsize = 0;
    vpGeti(vpc, VP_VIEW_X_SIZE, &xsize);
    vpGeti(vpc, VP_VIEW_Y_SIZE, &ysize);
    vpGeti(vpc, VP_VIEW_Z_SIZE, &zsize);
    printf("{\"type\":\"classify\",\"normals_ms\":%.3f,\"classify_ms\":%.3f,\"classify_scalars_ms\":%.3f,"
           "\"rle_bytes\":[%d,%d,%d]}\n", normals_ms, classify_ms, classify_scalars_ms, xsize, ysize, zsize);
    fflush(stdout);

    /* shading (examples/rendervolume.c) */
    static float shade_table[(VP_NORM_MAX + 1) * 3];
    CHECK(vpSetLookupShader(vpc, channels, 1, NORMAL_FIELD, shade_table,
                            (VP_NORM_MAX + 1) * channels * sizeof(float), 0, NULL, 0), "vpSetLookupShader");
    CHECK(vpSetMaterial(vpc, VP_MATERIAL0, VP_AMBIENT, VP_BOTH_SIDES, 0.18, 0.18, 0.18), "ambient");
    CHECK(vpSetMaterial(vpc, VP_MATERIAL0, VP_DIFFUSE, VP_BOTH_SIDES, 0.35, 0.35, 0.35), "diffuse");
    CHECK(vpSetMaterial(vpc, VP_MATERIAL0, VP_SPECULAR, VP_BOTH_SIDES, 0.39, 0.39, 0.39), "specular");
    CHECK(vpSetMaterial(vpc, VP_MATERIAL0, VP_SHINYNESS, VP_BOTH_SIDES, 10.0, 0.0, 0.0), "shininess");
    CHECK(vpSetLight(vpc, VP_LIGHT0, VP_DIRECTION, 0.3, 0.3, 1.0), "light direction");
    CHECK(vpSetLight(vpc, VP_LIGHT0, VP_COLOR, 1.0, 1.0, 1.0), "light colour");
    CHECK(vpEnable(vpc, VP_LIGHT0, 1), "light enable");
    if (depth_cue) {
        CHECK(vpSetDepthCueing(vpc, 1.4, 1.5), "vpSetDepthCueing");
        CHECK(vpEnable(vpc, VP_DEPTH_CUE, 1), "depth cue enable");
    }
    CHECK(vpSetd(vpc, VP_MAX_RAY_OPACITY, 0.95), "VP_MAX_RAY_OPACITY");

    int pixel_bytes = channels == 3 ? 4 : 2;
    int max_size = 0;
    for (int s = 0; s < nsizes; s++)
        if (sizes[s] > max_size) max_size = sizes[s];
    unsigned char *image = malloc((size_t)max_size * max_size * pixel_bytes);
    double *times = malloc(sizeof(double) * frames);
    if (image == NULL || times == NULL) die("out of memory (image)", NULL);

    for (int s = 0; s < nsizes; s++) {
        int size = sizes[s];
        CHECK(vpSetImage(vpc, image, size, size, size * pixel_bytes, channels == 3 ? VP_RGBA : VP_LUMINANCEA),
              "vpSetImage");
        /* the example's initial view; VP_CONCAT_LEFT: later rotations act in world (eye) space */
        CHECK(vpCurrentMatrix(vpc, VP_MODEL), "vpCurrentMatrix");
        CHECK(vpIdentityMatrix(vpc), "vpIdentityMatrix");
        CHECK(vpSeti(vpc, VP_CONCAT_MODE, VP_CONCAT_LEFT), "VP_CONCAT_MODE");
        CHECK(vpRotate(vpc, VP_Y_AXIS, 130.0), "vpRotate");
        CHECK(vpRotate(vpc, VP_X_AXIS, -15.0), "vpRotate");
        if (first != 0) CHECK(vpRotate(vpc, VP_Y_AXIS, 5.0 * first), "vpRotate");  /* start at frame `first` */
        CHECK(vpCurrentMatrix(vpc, VP_PROJECT), "vpCurrentMatrix");
        CHECK(vpIdentityMatrix(vpc), "vpIdentityMatrix");
        CHECK(vpWindow(vpc, VP_PARALLEL, -0.5, 0.5, -0.5, 0.5, -0.5, 0.5), "vpWindow");
        CHECK(vpCurrentMatrix(vpc, VP_MODEL), "vpCurrentMatrix");

        /* one untimed warm-up frame (allocates the intermediate image and depth-cue buffers) */
        CHECK(vpShadeTable(vpc), "vpShadeTable");
        CHECK(vpRenderClassifiedVolume(vpc), "vpRenderClassifiedVolume");

        int axis_count[3] = {0, 0, 0};
        double shade_total = 0;
        for (int n = 0; n < frames; n++) {
            double f0 = now_ms();
            CHECK(vpShadeTable(vpc), "vpShadeTable");
            double f1 = now_ms();
            CHECK(vpRenderClassifiedVolume(vpc), "vpRenderClassifiedVolume");
            times[n] = now_ms() - f0;
            shade_total += f1 - f0;
            int axis = -1;
            vpGeti(vpc, VP_VIEW_AXIS, &axis);
            if (axis >= 0 && axis < 3) axis_count[axis]++;
            if (first + n == save_frame && prefix != NULL) {
                char out_path[4096];
                vpMatrix4 model, screen;
                snprintf(out_path, sizeof(out_path), "%s_%d.pam", prefix, size);
                write_pam(out_path, image, size, size, pixel_bytes);
                vpGetMatrix(vpc, VP_MODEL, model);
                vpGetMatrix(vpc, VP_SCREEN, screen);
                printf("{\"type\":\"frame\",\"size\":%d,\"frame\":%d,\"path\":\"%s\",\"view_axis\":%d,",
                       size, first + n, out_path, axis);
                print_matrix("model", model);
                printf(",");
                print_matrix("screen", screen);
                printf("}\n");
            }
            CHECK(vpRotate(vpc, VP_Y_AXIS, 5.0), "vpRotate");
        }
        double total = 0;
        for (int n = 0; n < frames; n++) total += times[n];
        qsort(times, (size_t)frames, sizeof(double), compare_doubles);
        double median = frames % 2 ? times[frames / 2] : 0.5 * (times[frames / 2 - 1] + times[frames / 2]);
        printf("{\"type\":\"render\",\"size\":%d,\"frames\":%d,\"ms_per_frame\":%.3f,\"median_ms\":%.3f,"
               "\"min_ms\":%.3f,\"shade_table_ms\":%.3f,\"view_axis_frames\":[%d,%d,%d]}\n",
               size, frames, total / frames, median, times[0], shade_total / frames, axis_count[0], axis_count[1],
               axis_count[2]);
        fflush(stdout);
    }
    free(image);
    free(times);
    free(density);
    vpDestroyContext(vpc);
    free(raw);
    return 0;
}
