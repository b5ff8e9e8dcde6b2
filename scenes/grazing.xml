<!-- A flat BTF sample seen from above at 30 degrees, lit by a grazing sun (80 degrees from the
     normal): shows self-shadowing and parallax, the effects BTFs exist for.
     Parameters: btf, bsdf_type, uv_scale, spp, width, height, sun, filter_type, sampling. -->
<scene version="3.0.0">
    <default name="btf" value="material.rbtf"/>
    <default name="bsdf_type" value="btf"/>
    <default name="uv_scale" value="3"/>
    <default name="spp" value="64"/>
    <default name="width" value="320"/>
    <default name="height" value="240"/>
    <default name="sun" value="6"/>
    <default name="filter_type" value="stochastic"/>
    <default name="sampling" value="btf"/>

    <integrator type="path">
        <integer name="max_depth" value="3"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="35"/>
        <transform name="to_world">
            <lookat origin="0, -2.6, 1.5" target="0, 0, 0" up="0, 0, 1"/>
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

    <shape type="rectangle">
        <bsdf type="$bsdf_type">
            <string name="filename" value="$btf"/>
            <string name="uv_scale" value="$uv_scale"/>
            <string name="filter_type" value="$filter_type"/>
            <string name="sampling" value="$sampling"/>
        </bsdf>
    </shape>

    <emitter type="constant">
        <rgb name="radiance" value="0.08, 0.09, 0.11"/>
    </emitter>

    <emitter type="directional">
        <!-- 80 degrees from the normal, from the +x side -->
        <vector name="direction" value="-0.985, 0.0, -0.174"/>
        <rgb name="irradiance" value="$sun, $sun, $sun"/>
    </emitter>
</scene>
