<?xml version="1.0" encoding="UTF-8"?>
<component type="desktop-application">
  <id>studio.wrinkle.WrinkleStudio</id>
  <metadata_license>CC0-1.0</metadata_license>
  <project_license>MIT</project_license>
  <name>Wrinkle Studio</name>
  <developer id="studio.wrinkle">
    <name>Wrinkle Studio</name>
  </developer>
  <summary>Sketch realistic facial wrinkles with a pressure-sensitive stylus</summary>
  <description>
    <p>
      Draw on a 3D face with a pen and see realistic wrinkles appear: every stroke is augmented
      with wrinkle statistics extracted from real example faces (Kim et al., Computer Graphics
      Forum 2015). Pressure picks the wrinkle's scale; strokes stay editable vector data that can
      be reused on other faces.
    </p>
    <ul>
      <li>Statistics libraries from scans and photos, with scale, blend and per-region mix operators</li>
      <li>Stroke sets reusable across faces, with mirror symmetry</li>
      <li>Exports of normal maps, displacement maps and displaced meshes</li>
    </ul>
    <p>For makeup artists planning aging looks, character and game artists, and forensic artists.</p>
  </description>
  <launchable type="desktop-id">studio.wrinkle.WrinkleStudio.desktop</launchable>
  <icon type="stock">studio.wrinkle.WrinkleStudio</icon>
  <categories>
    <category>Graphics</category>
    <category>3DGraphics</category>
  </categories>
  <keywords>
    <keyword>wrinkles</keyword>
    <keyword>face</keyword>
    <keyword>normal map</keyword>
    <keyword>tablet</keyword>
  </keywords>
  <provides>
    <binary>wrinkle-studio</binary>
  </provides>
  <requires>
    <display_length compare="ge">1024</display_length>
  </requires>
  <recommends>
    <control>tablet</control>
    <control>pointing</control>
  </recommends>
  <content_rating type="oars-1.1"/>
  <releases>
    <release version="0.1.0" date="2026-12-14">
      <description><p>First release: the application, the statistics library and batch work on Dask.</p></description>
    </release>
  </releases>
</component>
