<!-- Draped cloth: a sheet (meshes/cloth.ply, made by make_assets.py) draped over a sphere,
     sky + sun.  Parameters: btf, bsdf_type, uv_scale, spp, width, height, sun, filter_type, sampling. -->
<scene version="3.0.0">
    <default name="btf" value="material.rbtf"/>
    <default name="bsdf_type" value="btf"/>
    <default name="uv_scale" value="5"/>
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
        <float name="fov" value="38"/>
        <transform name="to_world">
            <lookat origin="0.4, -3.6, 2.4" target="0, 0, 0.35" up="0, 0, 1"/>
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

    <shape type="ply">
        <string name="filename" value="meshes/cloth.ply"/>
        <bsdf type="$bsdf_type">
            <string name="filename" value="$btf"/>
            <string name="uv_scale" value="$uv_scale"/>
            <string name="filter_type" value="$filter_type"/>
            <string name="sampling" value="$sampling"/>
            <boolean name="two_sided" value="true"/>
        </bsdf>
    </shape>

    <shape type="rectangle">
        <transform name="to_world">
            <scale value="6"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.4, 0.4, 0.42"/>
        </bsdf>
    </shape>

    <emitter type="envmap">
        <string name="filename" value="textures/sky.exr"/>
        <float name="scale" value="0.6"/>
    </emitter>

    <emitter type="directional">
        <vector name="direction" value="0.5, 0.6, -0.62"/>
        <rgb name="irradiance" value="$sun, $sun, $sun"/>
    </emitter>
</scene>
