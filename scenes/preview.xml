<!-- Material preview: a BTF-covered sphere on a grey ground plane, sky + sun.
     Parameters: btf (file), bsdf_type (btf | pwt), uv_scale, spp, width, height, sun (sun irradiance), filter_type (stochastic | bilinear), sampling (btf | cosine). -->
<scene version="3.0.0">
    <default name="btf" value="material.rbtf"/>
    <default name="bsdf_type" value="btf"/>
    <default name="uv_scale" value="6, 3"/>
    <default name="spp" value="64"/>
    <default name="width" value="320"/>
    <default name="height" value="240"/>
    <default name="sun" value="2.5"/>
    <default name="filter_type" value="stochastic"/>
    <default name="sampling" value="btf"/>

    <integrator type="path">
        <integer name="max_depth" value="4"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="32"/>
        <transform name="to_world">
            <lookat origin="0, -5.2, 2.6" target="0, 0, 0.85" up="0, 0, 1"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$width"/>
            <integer name="height" value="$height"/>
            <rfilter type="gaussian"/>
        </film>
    </sensor>

    <shape type="sphere">
        <point name="center" value="0, 0, 1"/>
        <float name="radius" value="1"/>
        <bsdf type="$bsdf_type" id="material">
            <string name="filename" value="$btf"/>
            <string name="uv_scale" value="$uv_scale"/>
            <string name="filter_type" value="$filter_type"/>
            <string name="sampling" value="$sampling"/>
        </bsdf>
    </shape>

    <shape type="rectangle">
        <transform name="to_world">
            <scale value="6"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.45, 0.45, 0.45"/>
        </bsdf>
    </shape>

    <emitter type="envmap">
        <string name="filename" value="textures/sky.exr"/>
        <float name="scale" value="0.6"/>
    </emitter>

    <emitter type="directional">
        <vector name="direction" value="-0.45, 0.55, -0.7"/>
        <rgb name="irradiance" value="$sun, $sun, $sun"/>
    </emitter>
</scene>
