"""GLSL 3.30 sources of the generator's renderer (see renderer.py for the passes that use them).

Conventions shared by every program:
- Positions are in the OpenCV camera frame (metres); ``u_proj`` maps them to clip space so that a
  point projected by ``geometry.project_points`` to (u, v) lands at window coordinates
  (u + 0.5, v + 0.5). Window row j therefore holds image row j (no flip at read-back).
- Fragment outputs: location 0 colour, 1 camera depth z (metres, 0 = background), 2 part id / 255.
- ``finish`` turns linear radiance into display values: exposure, clamp, gamma 2.2. With
  ``u_linear`` = 1 it returns radiance untouched (sub-frame accumulation, background layer).
- Sensor noise is a separate pass over the finished image (``NOISE_FRAGMENT``).
"""

FINISH = """
uniform float u_exposure;
uniform int u_linear;

vec4 finish(vec3 radiance) {
    if (u_linear == 1) {
        return vec4(radiance, 1.0);
    }
    return vec4(pow(clamp(radiance * u_exposure, 0.0, 1.0), vec3(1.0 / 2.2)), 1.0);
}
"""

MODEL_VERTEX = """
#version 330
uniform mat3 u_R;
uniform vec3 u_t;
uniform mat4 u_proj;
uniform mat4 u_shadow_matrix;
uniform float u_normal_offset;
in vec3 in_position;
in vec3 in_normal;
in float in_part;
out vec3 v_cam;
out vec3 v_normal;
out vec3 v_body;
out vec3 v_body_normal;
out vec3 v_shadow;
flat out int v_part;

void main() {
    vec3 cam = u_R * in_position + u_t;
    vec3 normal = u_R * in_normal;
    v_cam = cam;
    v_normal = normal;
    v_body = in_position;
    v_body_normal = in_normal;
    v_part = int(in_part + 0.5);
    // Normal-offset shadow lookup: moving the point off the surface avoids shadow acne.
    v_shadow = (u_shadow_matrix * vec4(cam + normal * u_normal_offset, 1.0)).xyz;
    gl_Position = u_proj * vec4(cam, 1.0);
}
"""

MODEL_FRAGMENT = (
    """
#version 330
#define MAX_PARTS 16
uniform vec3 u_albedo[MAX_PARTS];
uniform vec3 u_specular[MAX_PARTS];
uniform float u_shininess[MAX_PARTS];
uniform int u_pattern[MAX_PARTS];
uniform vec3 u_sun_dir;
uniform float u_sun_intensity;
uniform vec3 u_sun_colour;
uniform float u_ambient;
uniform float u_specular_scale;
uniform float u_pattern_strength;
uniform int u_spot;
uniform vec3 u_spot_pos;
uniform vec3 u_spot_dir;
uniform float u_spot_cos_outer;
uniform float u_spot_cos_inner;
uniform float u_spot_reference;
uniform vec3 u_earth_dir;
uniform float u_earthshine;
uniform int u_shadows;
uniform sampler2DShadow u_shadow_map;
uniform sampler2D u_crinkle;
uniform int u_flat;
uniform float u_texture_contrast;
uniform float u_texture_cell;
uniform vec3 u_texture_offset;
in vec3 v_cam;
in vec3 v_normal;
in vec3 v_body;
in vec3 v_body_normal;
in vec3 v_shadow;
flat in int v_part;
layout(location = 0) out vec4 out_color;
layout(location = 1) out float out_depth;
layout(location = 2) out float out_part;
"""
    + FINISH
    + """
// 1 on the metallic gaps between solar cells (4 x 6.2 cm), 0 on the cells; filtered by fwidth so
// the grid fades instead of aliasing when a cell shrinks below a pixel.
float cell_gaps(vec2 p) {
    vec2 cell = vec2(0.04, 0.062);
    vec2 to_line = (0.5 - abs(fract(p / cell) - 0.5)) * cell;
    vec2 footprint = max(fwidth(p), vec2(1e-6));
    vec2 line = 1.0 - smoothstep(vec2(0.0012), vec2(0.0012) + footprint, to_line);
    float coverage = clamp(0.0024 / max(footprint.x, footprint.y), 0.0, 1.0);
    return mix(0.06, max(line.x, line.y), coverage);
}

// A hash of a lattice point in [0, 1) (Dave Hoskins' hash without sine: the same on every GPU).
float lattice_hash(vec3 p) {
    p = fract(p * 0.1031);
    p += dot(p, p.zyx + 31.32);
    return fract((p.x + p.y) * p.z);
}

// Value noise in [0, 1], one octave: the lattice's hashes blended trilinearly with a smooth step.
float value_noise(vec3 p) {
    vec3 i = floor(p);
    vec3 f = fract(p);
    f = f * f * (3.0 - 2.0 * f);
    float x00 = mix(lattice_hash(i), lattice_hash(i + vec3(1, 0, 0)), f.x);
    float x10 = mix(lattice_hash(i + vec3(0, 1, 0)), lattice_hash(i + vec3(1, 1, 0)), f.x);
    float x01 = mix(lattice_hash(i + vec3(0, 0, 1)), lattice_hash(i + vec3(1, 0, 1)), f.x);
    float x11 = mix(lattice_hash(i + vec3(0, 1, 1)), lattice_hash(i + vec3(1, 1, 1)), f.x);
    return mix(mix(x00, x10, f.y), mix(x01, x11, f.y), f.z);
}

// The albedo texture of Surface, per channel in [0, 1]: a grey pattern of two octaves and a
// weaker one of its own per channel (a mottled colour), each part at its own place in the noise.
vec3 albedo_texture(vec3 body, int part) {
    vec3 p = body / u_texture_cell + u_texture_offset + float(part) * vec3(7.31, 3.17, 5.53);
    float grey = 0.65 * value_noise(p) + 0.35 * value_noise(2.03 * p + 17.0);
    vec3 colour = vec3(value_noise(p + 41.0), value_noise(p + 59.0), value_noise(p + 83.0));
    return 0.7 * vec3(grey) + 0.3 * colour;
}

void main() {
    int part = v_part;
    vec3 geometric = normalize(v_normal);
    if (u_flat == 1) {
        // The triangle's own plane from the screen-space derivatives, turned to the side the
        // mesh's normal is on (the derivatives' handedness follows the window, not the mesh).
        vec3 face = cross(dFdx(v_cam), dFdy(v_cam));
        if (dot(face, face) > 1e-20) {
            face = normalize(face);
            geometric = dot(face, geometric) < 0.0 ? -face : face;
        }
    }
    vec3 n = geometric;
    vec3 albedo = u_albedo[part];
    if (u_texture_contrast > 0.0) {
        albedo *= 1.0 + u_texture_contrast * (2.0 * albedo_texture(v_body, part) - 1.0);
    }
    vec3 spec = u_specular[part];
    float shininess = u_shininess[part];
    int pattern = u_pattern[part];
    if (pattern == 1) {
        // MLI lies on flat faces: look the crinkles up in the face's own plane (one 2D fetch).
        vec3 a = abs(v_body_normal);
        vec2 plane = a.x > a.y && a.x > a.z ? v_body.yz : (a.y > a.z ? v_body.zx : v_body.xy);
        vec4 crinkle = texture(u_crinkle, plane * 0.9);
        if (u_pattern_strength != 1.0) {  // exactly the default foil at 1 (same bytes)
            crinkle = 0.5 + u_pattern_strength * (crinkle - 0.5);
        }
        n = normalize(n + 0.6 * (crinkle.xyz - 0.5));
        albedo *= 0.7 + 0.6 * crinkle.w;
    } else if (pattern == 2) {
        float gap = cell_gaps(v_body.yz);
        albedo = mix(albedo, vec3(0.45, 0.45, 0.47), gap);
        spec = mix(spec, vec3(0.5), gap);
    }
    vec3 L = u_sun_dir;
    vec3 sun = u_sun_intensity * u_sun_colour;
    if (u_spot == 1) {
        // A lab lamp at a finite distance: inverse-square falloff about u_spot_reference metres and
        // a cone with a soft edge. (Its shadows come from a parallel projection along the lamp's
        // direction to the body origin, set per frame: the body is small against that distance.)
        vec3 to_lamp = u_spot_pos - v_cam;
        float d = length(to_lamp);
        L = to_lamp / d;
        float cone = smoothstep(u_spot_cos_outer, u_spot_cos_inner, dot(-L, u_spot_dir));
        sun *= cone * (u_spot_reference * u_spot_reference) / (d * d);
    }
    vec3 V = normalize(-v_cam);
    // Faces turned away from the Sun get no direct light, whatever the perturbed normal says.
    float facing = smoothstep(0.0, 0.03, dot(geometric, L));
    float lit = facing;
    if (u_shadows == 1 && facing > 0.0) {
        lit *= texture(u_shadow_map, v_shadow);
    }
    float ndl = max(dot(n, L), 0.0);
    vec3 H = normalize(L + V);
    float blinn = pow(max(dot(n, H), 0.0), shininess) * (shininess + 8.0) / 8.0;
    vec3 radiance = albedo * (sun * ndl * lit + u_ambient
                              + u_earthshine * max(dot(n, u_earth_dir), 0.0));
    radiance += spec * u_specular_scale * sun * lit * ndl * blinn;
    out_color = finish(radiance);
    out_depth = v_cam.z;
    out_part = float(part) / 255.0;
}
"""
)

SHADOW_VERTEX = """
#version 330
uniform mat3 u_R;
uniform vec3 u_t;
uniform mat4 u_light_ndc;
in vec3 in_position;
void main() {
    gl_Position = u_light_ndc * vec4(u_R * in_position + u_t, 1.0);
}
"""

SHADOW_FRAGMENT = """
#version 330
void main() {
}
"""

# A triangle covering the viewport, from gl_VertexID alone (no vertex buffer).
FULLSCREEN_VERTEX = """
#version 330
void main() {
    vec2 corner = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
    gl_Position = vec4(corner * 2.0 - 1.0, 0.0, 1.0);
}
"""

BACKGROUND_FRAGMENT = (
    """
#version 330
uniform mat3 u_K_inv;
uniform int u_has_earth;
uniform vec3 u_earth_centre;
uniform mat3 u_earth_R;
uniform vec3 u_sun_dir;
uniform float u_sun_intensity;
uniform float u_atmosphere;
uniform sampler2D u_base;
uniform sampler3D u_detail;
layout(location = 0) out vec4 out_color;
layout(location = 1) out float out_depth;
layout(location = 2) out float out_part;
"""
    + FINISH
    + """
vec3 earth_radiance(vec3 d, vec3 n) {
    vec3 pe = u_earth_R * n;
    float lon = atan(pe.y, pe.x);
    float lat = asin(clamp(pe.z, -1.0, 1.0));
    vec4 base = texture(u_base, vec2(lon * 0.15915494 + 0.5, lat * 0.31830989 + 0.5));
    vec4 n1 = texture(u_detail, pe * 5.0);
    vec4 n2 = texture(u_detail, pe * 37.0);
    vec4 n3 = texture(u_detail, pe * 263.0);
    vec4 n4 = texture(u_detail, pe * 1871.0);
    float landness = base.r + 0.12 * (n1.r - 0.5) + 0.08 * (n2.r - 0.5) + 0.05 * (n3.r - 0.5);
    float land = smoothstep(0.49, 0.51, landness);
    float dry = clamp(base.b + 0.4 * (n2.g - 0.5) + 0.25 * (n3.g - 0.5), 0.0, 1.0);
    vec3 ground = mix(vec3(0.03, 0.055, 0.02), vec3(0.24, 0.17, 0.09), dry) * (0.75 + 0.5 * n3.b);
    vec3 surface = mix(vec3(0.004, 0.016, 0.05), ground, land);
    surface = mix(surface, vec3(0.7, 0.72, 0.75), clamp(base.a + 0.3 * (n2.a - 0.5), 0.0, 1.0));
    float structure = 0.5 * n1.b + 0.27 * n2.b + 0.15 * n3.b + 0.08 * n4.b;
    float threshold = 0.82 - 0.45 * base.g;
    float cloud = 0.92 * smoothstep(threshold - 0.03, threshold + 0.22, structure);
    vec3 albedo = mix(surface, vec3(0.72), cloud);
    float mu = dot(n, u_sun_dir);
    vec3 color = albedo * max(mu, 0.0) * u_sun_intensity;
    vec3 h = normalize(u_sun_dir - d);
    float glint = pow(max(dot(n, h), 0.0), 250.0) * step(0.0, mu);
    color += 0.5 * (1.0 - land) * (1.0 - cloud) * glint * u_sun_intensity;
    // Rayleigh-like haze, thicker towards the limb, bluish, only where the air is sunlit.
    float grazing = 1.0 - max(dot(n, -d), 0.0);
    float haze = 0.08 + 0.5 * grazing * grazing * grazing;
    vec3 sky = vec3(0.1, 0.22, 0.55) * smoothstep(-0.15, 0.35, mu) * u_sun_intensity;
    return mix(color, sky, haze);
}

void main() {
    vec3 d = normalize(u_K_inv * vec3(gl_FragCoord.xy - 0.5, 1.0));
    vec3 radiance = vec3(0.0);
    if (u_has_earth == 1) {
        vec3 c = u_earth_centre;
        float b = dot(d, c);
        float cc = dot(c, c);
        float disc = b * b - cc + 1.0;
        if (b > 0.0 && disc > 0.0) {
            float s = b - sqrt(disc);
            radiance = earth_radiance(d, normalize(s * d - c));
        } else if (b > 0.0) {
            // The thin glowing limb: ray altitude above the surface at closest approach.
            vec3 closest = b * d - c;
            float altitude = length(closest) - 1.0;
            float mu = dot(closest / (1.0 + altitude), u_sun_dir);
            float glow = exp(-altitude / (0.3 * u_atmosphere)) * smoothstep(-0.2, 0.3, mu);
            radiance = 0.5 * vec3(0.12, 0.28, 0.7) * glow * u_sun_intensity * step(altitude, 4.0 * u_atmosphere);
        }
    }
    out_color = finish(radiance);
    out_depth = 0.0;
    out_part = 0.0;
}
"""
)

STAR_VERTEX = """
#version 330
uniform mat4 u_proj;
uniform int u_has_earth;
uniform vec3 u_earth_centre;
in vec3 in_dir;
in float in_flux;
out float v_flux;
void main() {
    v_flux = in_flux;
    if (u_has_earth == 1) {
        float b = dot(in_dir, u_earth_centre);
        if (b > 0.0 && b * b - dot(u_earth_centre, u_earth_centre) + 1.0 > 0.0) {
            v_flux = 0.0;  // behind the Earth
        }
    }
    gl_Position = u_proj * vec4(in_dir * 50.0, 1.0);
    gl_PointSize = 1.0;
}
"""

STAR_FRAGMENT = """
#version 330
uniform float u_exposure;
uniform int u_linear;
in float v_flux;
layout(location = 0) out vec4 out_color;
layout(location = 1) out float out_depth;
layout(location = 2) out float out_part;
void main() {
    // Drawn with additive blending over the background, so depth and part stay 0.
    float c = u_linear == 1 ? v_flux : pow(clamp(v_flux * u_exposure, 0.0, 1.0), 1.0 / 2.2);
    out_color = vec4(c, c, c, 0.0);
    out_depth = 0.0;
    out_part = 0.0;
}
"""

ACCUMULATE_FRAGMENT = """
#version 330
uniform sampler2D u_source;
uniform float u_weight;
layout(location = 0) out vec4 out_color;
void main() {
    out_color = texelFetch(u_source, ivec2(gl_FragCoord.xy), 0) * u_weight;
}
"""

# Composites the spacecraft layer (premultiplied linear radiance, alpha = coverage, zero outside
# u_rect = (x0, y0, x1, y1) window pixels) over the linear background, then finishes the result.
COMPOSITE_FRAGMENT = (
    """
#version 330
uniform sampler2D u_layer;
uniform sampler2D u_background;
uniform ivec4 u_rect;
layout(location = 0) out vec4 out_color;
"""
    + FINISH
    + """
void main() {
    ivec2 pixel = ivec2(gl_FragCoord.xy);
    vec4 layer = vec4(0.0);
    if (all(greaterThanEqual(pixel, u_rect.xy)) && all(lessThan(pixel, u_rect.zw))) {
        layer = texelFetch(u_layer, pixel, 0);
    }
    vec3 background = texelFetch(u_background, pixel, 0).rgb;
    out_color = finish(layer.rgb + (1.0 - layer.a) * background);
}
"""
)

# Sensor noise on the display image: Gaussian with variance read^2 + shot * value (values in [0, 1]),
# drawn from an integer hash of (pixel, seed), so it is reproducible on every GL implementation.
NOISE_FRAGMENT = """
#version 330
uniform sampler2D u_source;
uniform int u_noise_seed;
uniform float u_read_noise;
uniform float u_shot_noise;
layout(location = 0) out vec4 out_color;

// Integer hash (PCG output permutation).
uint hash_u32(uint x) {
    uint state = x * 747796405u + 2891336453u;
    uint word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

// Sum of four uniform bytes, standardised: close to a standard normal (Irwin-Hall, n = 4) and far
// cheaper than Box-Muller's log and cos on a CPU rasteriser.
float gaussian(uint h) {
    uvec4 bytes = uvec4(h, h >> 8u, h >> 16u, h >> 24u) & 255u;
    float total = float(bytes.x + bytes.y + bytes.z + bytes.w) + 2.0;
    return (total / 256.0 - 2.0) * 1.7320508;
}

void main() {
    ivec2 pixel = ivec2(gl_FragCoord.xy);
    vec3 c = texelFetch(u_source, pixel, 0).rgb;
    uint h = hash_u32(uint(pixel.x) ^ hash_u32(uint(pixel.y) ^ hash_u32(uint(u_noise_seed))));
    uint h2 = hash_u32(h);
    uint h3 = hash_u32(h2);
    vec3 g = vec3(gaussian(h), gaussian(h2), gaussian(h3));
    out_color = vec4(c + g * sqrt(u_read_noise * u_read_noise + u_shot_noise * c), 1.0);
}
"""
