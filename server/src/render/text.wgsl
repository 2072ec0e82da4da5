// Trident snapshots' text: quads that sample the glyph atlas (8-bit coverage, mipmapped), in
// the label's colour; blended over the scene.

@group(0) @binding(0) var atlas: texture_2d<f32>;
@group(0) @binding(1) var atlas_sampler: sampler;

struct TextOut {
    @builtin(position) position: vec4<f32>,
    @location(0) uv: vec2<f32>,
    @location(1) color: vec4<f32>,
};

@vertex
fn vs_main(@location(0) position: vec2<f32>, @location(1) uv: vec2<f32>, @location(2) color: vec4<f32>) -> TextOut {
    var out: TextOut;
    out.position = vec4<f32>(position, 0.0, 1.0);
    out.uv = uv;
    out.color = color;
    return out;
}

@fragment
fn fs_main(in: TextOut) -> @location(0) vec4<f32> {
    // Blending happens in linear light, which makes antialiased text look thin and pale; a
    // gamma on the coverage gives it the weight it has on screen.
    let coverage = pow(textureSample(atlas, atlas_sampler, in.uv).r, 0.6);
    return vec4<f32>(in.color.rgb, in.color.a * coverage);
}
