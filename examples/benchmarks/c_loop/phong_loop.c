/* The hand-written fused C loop the shading stage is measured against.
 *
 * One pass over the pixels of a planar (channels-first) float32 G-buffer, every light
 * inside it: the lecture convention of docs/lighting.md with point lights only,
 * per-pixel ka/kd/ks/shininess maps and the global ambient. The plain loop a graphics
 * programmer would write first, built as fast as the compiler makes it: -O3 -march=native
 * -ffast-math, and OpenMP over the pixels (both cores).
 *
 * Layout: position, normal, ka, kd, ks are 3 x N; shininess and mask N; lights L x 3
 * (position, diffuse, specular) and L x 3 attenuation (c0, c1, c2); out 3 x N.
 */
#include <math.h>

void phong_point_lights(int n, const float *position, const float *normal, const float *ka,
                        const float *kd, const float *ks, const float *shininess, const float *mask,
                        const float *eye, const float *ambient, int lights, const float *light_position,
                        const float *light_diffuse, const float *light_specular,
                        const float *attenuation, float *out) {
    #pragma omp parallel for schedule(static)
    for (int i = 0; i < n; ++i) {
        if (mask[i] <= 0.5f) {
            out[i] = out[n + i] = out[2 * n + i] = 0.0f;
            continue;
        }
        float px = position[i], py = position[n + i], pz = position[2 * n + i];
        float nx = normal[i], ny = normal[n + i], nz = normal[2 * n + i];
        float inv = 1.0f / sqrtf(nx * nx + ny * ny + nz * nz);
        nx *= inv; ny *= inv; nz *= inv;
        float vx = eye[0] - px, vy = eye[1] - py, vz = eye[2] - pz;
        inv = 1.0f / sqrtf(vx * vx + vy * vy + vz * vz);
        vx *= inv; vy *= inv; vz *= inv;
        float alpha = shininess[i];
        float diffuse[3] = {0, 0, 0}, specular[3] = {0, 0, 0};
        for (int k = 0; k < lights; ++k) {
            float lx = light_position[3 * k] - px, ly = light_position[3 * k + 1] - py,
                  lz = light_position[3 * k + 2] - pz;
            float d = sqrtf(lx * lx + ly * ly + lz * lz);
            lx /= d; ly /= d; lz /= d;
            const float *c = attenuation + 3 * k;
            float att = 1.0f / (c[0] + c[1] * d + c[2] * d * d);
            float n_dot_l = nx * lx + ny * ly + nz * lz;
            if (n_dot_l <= 0.0f) continue;
            float rx = 2 * n_dot_l * nx - lx, ry = 2 * n_dot_l * ny - ly, rz = 2 * n_dot_l * nz - lz;
            float r_dot_v = rx * vx + ry * vy + rz * vz;
            float highlight = r_dot_v > 0.0f ? powf(r_dot_v, alpha) : 0.0f;
            for (int ch = 0; ch < 3; ++ch) {
                diffuse[ch] += att * light_diffuse[3 * k + ch] * n_dot_l;
                specular[ch] += att * light_specular[3 * k + ch] * highlight;
            }
        }
        for (int ch = 0; ch < 3; ++ch)
            out[ch * n + i] = ka[ch * n + i] * ambient[ch] + kd[ch * n + i] * diffuse[ch]
                              + ks[ch * n + i] * specular[ch];
    }
}
