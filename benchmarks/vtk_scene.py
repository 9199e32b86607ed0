"""What the benchmarks that run VTK share: the orbit cameras, the volume as
vtkImageData, an off-screen window, camera placement and frame capture."""

from __future__ import annotations

import numpy as np


def cameras(vol, frames):
    """``frames`` orbit cameras, azimuth 30° + 360°·i/frames, elevation 25°."""
    import fieldray as fr

    return [fr.Camera.orbit(vol, azimuth=30 + 360 * i / frames, elevation=25)
            for i in range(frames)]


def image_data(vol):
    """A fieldray Volume as vtkImageData (same samples, spacing, origin)."""
    import vtk
    from vtk.util import numpy_support

    img = vtk.vtkImageData()
    img.SetDimensions(vol.shape[2], vol.shape[1], vol.shape[0])
    img.SetSpacing(vol.spacing)
    img.SetOrigin(vol.origin)
    img.GetPointData().SetScalars(numpy_support.numpy_to_vtk(
        np.ascontiguousarray(vol.array).ravel(), deep=True))
    return img


def offscreen(actor, size):
    """``(renderer, window)``: an off-screen ``size × size`` window showing
    the volume ``actor`` on black."""
    import vtk

    ren = vtk.vtkRenderer()
    ren.AddVolume(actor)
    ren.SetBackground(0, 0, 0)
    win = vtk.vtkRenderWindow()
    win.SetOffScreenRendering(1)
    win.AddRenderer(ren)
    win.SetSize(size, size)
    return ren, win


def place(ren, cam):
    """Put a fieldray camera on VTK's active camera."""
    c = ren.GetActiveCamera()
    c.SetPosition(cam.eye)
    c.SetFocalPoint(cam.target)
    c.SetViewUp(cam.up)
    c.SetViewAngle(cam.fov)
    ren.ResetCameraClippingRange()


def capture(win, size):
    """The last rendered frame as uint8 RGB, row 0 at the top."""
    import vtk
    from vtk.util import numpy_support

    w2i = vtk.vtkWindowToImageFilter()
    w2i.SetInput(win)
    w2i.ReadFrontBufferOff()
    w2i.Update()
    px = numpy_support.vtk_to_numpy(w2i.GetOutput().GetPointData().GetScalars())
    return np.ascontiguousarray(px.reshape(size, size, -1)[::-1, :, :3])
