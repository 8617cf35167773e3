#version 330 core
// Writes (triangle index + 1) as a 24-bit integer in RGB; 0 is the background.
// pyrender's SEG pass disables multisampling, so every pixel holds one triangle's exact id.
out vec4 frag_color;

void main()
{
    int id = gl_PrimitiveID + 1;
    frag_color = vec4(float(id & 255), float((id >> 8) & 255), float((id >> 16) & 255), 255.0) / 255.0;
}
