//! The Vulkan/wgpu-hal interop of the OpenXR path, and the only `unsafe` code in the operator
//! side: the Vulkan instance and device made *through the runtime* (`xrCreateVulkanInstanceKHR`,
//! `xrGetVulkanGraphicsDevice2KHR`, `xrCreateVulkanDeviceKHR`) with the extensions and features
//! wgpu-hal asks for and wrapped into wgpu (`wgpu::hal::vulkan::Instance::from_raw`,
//! `Adapter::device_from_raw`, `wgpu::Instance::from_hal`, `create_adapter_from_hal`,
//! `create_device_from_hal`); the session bound to that device; each eye's swapchain images
//! wrapped as wgpu textures wgpu never destroys (`texture_from_raw`, `create_texture_from_hal`:
//! the runtime owns them); loading the OpenXR loader and the one raw OpenXR query the `openxr`
//! crate has no safe call for.
//!
//! Every `unsafe` block says why it is sound; the functions the rest of `xr` calls are safe, and
//! what they need (the handles belong together) holds by construction: [`VulkanSession`] is the
//! only way to get a session, and its swapchains are wrapped for its own device.
//!
//! Must not: run the frame loop, draw, or hold session state (that is [`super::session`]).

#![allow(unsafe_code)]

use std::ffi::{CStr, c_char};
use std::path::Path;
use std::sync::Arc;

use ash::vk::{self, Handle};
use openxr as xr;
use openxr::sys::platform::VkGetInstanceProcAddr as XrGetInstanceProcAddr;
use wgpu::hal::api::Vulkan;

use super::{XrError, xr_err};
use crate::render::Gpu;

/// Per eye: its swapchain images wrapped as wgpu textures and render views.
#[derive(Debug)]
pub(super) struct EyeImages {
    pub(super) textures: Vec<wgpu::Texture>,
    pub(super) views: Vec<wgpu::TextureView>,
    pub(super) width: u32,
    pub(super) height: u32,
}

/// Load the OpenXR loader: `path`, or the platform's (`libopenxr_loader.so.1` on Linux) from
/// the dynamic linker's search path.
pub(super) fn load_entry(path: Option<&Path>) -> Result<xr::Entry, xr::EntryError> {
    // SAFETY: the library (the platform's loader name, or `path`) is taken to be an OpenXR
    // loader conforming to the spec (the precondition of `Entry::load`/`load_from`); a missing
    // library is an error, not UB.
    unsafe {
        match path {
            Some(path) => xr::Entry::load_from(path, &()),
            None => xr::Entry::load(&()),
        }
    }
}

/// Swapchain formats kubi can draw into, best first: `(Vulkan format, wgpu texture format,
/// the view format the renderer draws with)`. sRGB images are drawn through a UNORM view, so
/// the camera's (sRGB-encoded) bytes reach the image unchanged and the compositor decodes them
/// as sRGB; a UNORM swapchain would be shown as if the bytes were linear (too bright).
const FORMATS: [(vk::Format, wgpu::TextureFormat, wgpu::TextureFormat); 4] = [
    (
        vk::Format::R8G8B8A8_SRGB,
        wgpu::TextureFormat::Rgba8UnormSrgb,
        wgpu::TextureFormat::Rgba8Unorm,
    ),
    (
        vk::Format::B8G8R8A8_SRGB,
        wgpu::TextureFormat::Bgra8UnormSrgb,
        wgpu::TextureFormat::Bgra8Unorm,
    ),
    (
        vk::Format::R8G8B8A8_UNORM,
        wgpu::TextureFormat::Rgba8Unorm,
        wgpu::TextureFormat::Rgba8Unorm,
    ),
    (
        vk::Format::B8G8R8A8_UNORM,
        wgpu::TextureFormat::Bgra8Unorm,
        wgpu::TextureFormat::Bgra8Unorm,
    ),
];

/// One of [`FORMATS`], made only by [`SwapchainFormat::choose`]: the Vulkan format of the
/// swapchain and the wgpu formats its images are wrapped with always belong together.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct SwapchainFormat(usize);

impl SwapchainFormat {
    /// The best of [`FORMATS`] among the runtime's `offered` (Vulkan format numbers).
    pub(super) fn choose(offered: &[u32]) -> Option<Self> {
        FORMATS
            .iter()
            .position(|(f, _, _)| offered.contains(&(f.as_raw() as u32)))
            .map(SwapchainFormat)
    }

    fn formats(self) -> (vk::Format, wgpu::TextureFormat, wgpu::TextureFormat) {
        FORMATS[self.0.min(FORMATS.len() - 1)]
    }

    /// The format the renderer draws with (a UNORM view of the swapchain's images).
    pub(super) fn view(self) -> wgpu::TextureFormat {
        self.formats().2
    }
}

/// The Vulkan device the runtime chose, wrapped into wgpu, and the OpenXR session bound to it.
/// Field order is drop order: the session before the device it uses.
pub(super) struct VulkanSession {
    stream: xr::FrameStream<xr::Vulkan>,
    waiter: xr::FrameWaiter,
    session: xr::Session<xr::Vulkan>,
    gpu: Arc<Gpu>,
}

impl VulkanSession {
    /// Create the Vulkan instance and device through the runtime for `system`, wrap them into
    /// wgpu, and create the session on them.
    pub(super) fn new(instance: &xr::Instance, system: xr::SystemId) -> Result<Self, XrError> {
        let vkx = create_vulkan(&XrVulkan { instance, system })?;
        let gpu = Arc::new(vkx.gpu);
        // SAFETY: the handles were created for this `system` through this instance
        // (xrCreateVulkanInstanceKHR / xrGetVulkanGraphicsDevice2KHR / xrCreateVulkanDeviceKHR);
        // wgpu owns the device's queue `queue_family`/0 and submits to it only from the thread
        // that calls `XrSession::end_frame`, which also makes the swapchain calls (external
        // sync); the device outlives the session (`gpu` is dropped after it, here and in
        // `XrSession`).
        let (session, waiter, stream) = unsafe {
            instance.create_session::<xr::Vulkan>(
                system,
                &xr::vulkan::SessionCreateInfo {
                    instance: vkx.raw_instance.as_raw() as usize as *const _,
                    physical_device: vkx.physical_device.as_raw() as usize as *const _,
                    device: vkx.raw_device.as_raw() as usize as *const _,
                    queue_family_index: vkx.queue_family,
                    queue_index: 0,
                },
            )
        }
        .map_err(xr_err("xrCreateSession"))?;
        Ok(VulkanSession {
            stream,
            waiter,
            session,
            gpu,
        })
    }

    /// The session.
    pub(super) fn session(&self) -> &xr::Session<xr::Vulkan> {
        &self.session
    }

    /// One eye's swapchain of `width`×`height` images of `format`, created with MUTABLE_FORMAT
    /// so the renderer can draw through a view of [`SwapchainFormat::view`], and its images
    /// wrapped as wgpu textures on this session's device.
    pub(super) fn eye_swapchain(
        &self,
        (width, height): (u32, u32),
        format: SwapchainFormat,
        label: &'static str,
    ) -> Result<(xr::Swapchain<xr::Vulkan>, EyeImages), XrError> {
        let (vk_format, tex_format, view_format) = format.formats();
        let swapchain = self
            .session
            .create_swapchain(&xr::SwapchainCreateInfo {
                create_flags: xr::SwapchainCreateFlags::EMPTY,
                usage_flags: xr::SwapchainUsageFlags::COLOR_ATTACHMENT
                    | xr::SwapchainUsageFlags::TRANSFER_SRC
                    | xr::SwapchainUsageFlags::MUTABLE_FORMAT,
                format: vk_format.as_raw() as u32,
                sample_count: 1,
                width,
                height,
                face_count: 1,
                array_size: 1,
                mip_count: 1,
            })
            .map_err(xr_err("xrCreateSwapchain"))?;
        let images = swapchain
            .enumerate_images()
            .map_err(xr_err("xrEnumerateSwapchainImages"))?;
        // SAFETY: `images` are the VkImages the runtime created on this session's device (the
        // one `self.gpu` wraps) for the swapchain just created with exactly what `wrap_images`
        // describes: `width`×`height`, one layer, one mip, `vk_format` (`tex_format` in wgpu: one
        // row of `FORMATS`),
        // COLOR_ATTACHMENT | TRANSFER_SRC usage and MUTABLE_FORMAT; the runtime hands color
        // swapchain images over in COLOR_ATTACHMENT_OPTIMAL (XR_KHR_vulkan_enable2), i.e.
        // COLOR_TARGET. `XrSession` drops the textures (and waits for the GPU) before the
        // swapchain.
        let eye = unsafe {
            wrap_images(
                &self.gpu.device,
                &images,
                (width, height),
                tex_format,
                view_format,
                label,
                wgpu::TextureUses::COLOR_TARGET,
            )
        }?;
        Ok((swapchain, eye))
    }

    /// The parts, for the session's owner: the device, the session, its frame waiter and stream.
    pub(super) fn into_parts(
        self,
    ) -> (
        Arc<Gpu>,
        xr::Session<xr::Vulkan>,
        xr::FrameWaiter,
        xr::FrameStream<xr::Vulkan>,
    ) {
        (self.gpu, self.session, self.waiter, self.stream)
    }
}

/// What creating the Vulkan objects through OpenXR gives.
struct VulkanThroughXr {
    gpu: Gpu,
    raw_instance: vk::Instance,
    physical_device: vk::PhysicalDevice,
    raw_device: vk::Device,
    queue_family: u32,
}

/// `XrSystemEyeGazeInteractionPropertiesEXT::supportsEyeGazeInteraction`.
pub(super) fn supports_eye_gaze(
    instance: &xr::Instance,
    system: xr::SystemId,
) -> Result<bool, XrError> {
    let mut gaze = xr::sys::SystemEyeGazeInteractionPropertiesEXT::out(std::ptr::null_mut());
    let mut props = xr::sys::SystemProperties::out(gaze.as_mut_ptr().cast());
    // SAFETY: `props` heads a valid output chain (`out` wrote each struct's type and next
    // pointer; `gaze` outlives the call); the runtime fills both structs on success, and we read
    // `gaze` only then.
    let supported = unsafe {
        let r =
            (instance.fp().get_system_properties)(instance.as_raw(), system, props.as_mut_ptr());
        if r != xr::sys::Result::SUCCESS {
            return Err(xr_err("xrGetSystemProperties(eye gaze)")(r));
        }
        gaze.assume_init().supports_eye_gaze_interaction
    };
    Ok(supported.into())
}

/// Wrap one eye's swapchain images as wgpu textures (not owned by wgpu) and their render views
/// (of `view_format`). `initial`: the state the images are in when wgpu first sees them.
///
/// # Safety
///
/// Each of `images` is a live `VkImage` of `device`'s Vulkan device, created as this function's
/// `hal_desc` says (`width`×`height`, one layer, one mip, `format`, COLOR_ATTACHMENT |
/// TRANSFER_SRC usage, MUTABLE_FORMAT when `view_format` differs), currently in the state
/// `initial`, and outlives the returned textures; nothing but wgpu uses it meanwhile.
unsafe fn wrap_images(
    device: &wgpu::Device,
    images: &[u64],
    (width, height): (u32, u32),
    format: wgpu::TextureFormat,
    view_format: wgpu::TextureFormat,
    label: &'static str,
    initial: wgpu::TextureUses,
) -> Result<EyeImages, XrError> {
    let view_formats: Vec<wgpu::TextureFormat> = if view_format == format {
        Vec::new()
    } else {
        vec![view_format]
    };
    let size = wgpu::Extent3d {
        width,
        height,
        depth_or_array_layers: 1,
    };
    let usage = wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC;
    let desc = wgpu::TextureDescriptor {
        label: Some(label),
        size,
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format,
        usage,
        view_formats: &view_formats,
    };
    let hal_desc = wgpu::hal::TextureDescriptor {
        label: Some(label),
        size,
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format,
        usage: wgpu::TextureUses::COLOR_TARGET | wgpu::TextureUses::COPY_SRC,
        memory_flags: wgpu::hal::MemoryFlags::empty(),
        view_formats: view_formats.clone(),
    };
    // SAFETY: `device` was created by `create_vulkan` from the Vulkan backend, so the downcast
    // succeeds or returns None; the guard is used only within this function.
    let hal_device = unsafe { device.as_hal::<Vulkan>() }
        .ok_or_else(|| XrError::Wgpu("the device is not a Vulkan device".into()))?;
    let mut textures = Vec::with_capacity(images.len());
    let mut views = Vec::with_capacity(images.len());
    for &image in images {
        // SAFETY: `image` is a VkImage the runtime created on this device for a swapchain of
        // exactly `hal_desc` (size, one layer, one mip, `format`, COLOR_ATTACHMENT | TRANSFER_SRC
        // usage, MUTABLE_FORMAT so a UNORM view of an sRGB image is allowed). The no-op drop
        // callback tells wgpu-hal not to destroy it, and `TextureMemory::External` not to free its
        // memory: the runtime owns both, and `XrSession` drops these textures (and waits for the
        // GPU) before the swapchain.
        let hal_texture = unsafe {
            hal_device.texture_from_raw(
                vk::Image::from_raw(image),
                &hal_desc,
                Some(Box::new(|| {})),
                wgpu::hal::vulkan::TextureMemory::External,
            )
        };
        // SAFETY: `hal_texture` was made from this device's handle just above, respecting
        // `desc`; `initial` is the image's real state: COLOR_TARGET for a runtime's image (it
        // hands color swapchain images over in COLOR_ATTACHMENT_OPTIMAL, the
        // XR_KHR_vulkan_enable2 rule), UNINITIALIZED for a fresh image (the tests).
        let texture =
            unsafe { device.create_texture_from_hal::<Vulkan>(hal_texture, &desc, initial) };
        views.push(texture.create_view(&wgpu::TextureViewDescriptor {
            label: Some(label),
            format: Some(view_format),
            ..Default::default()
        }));
        textures.push(texture);
    }
    Ok(EyeImages {
        textures,
        views,
        width,
        height,
    })
}

/// The Vulkan versions, as wgpu-hal's own instance creation picks them: `(the loader's instance
/// version, the `apiVersion` of the application info)`. The latter is 1.3, the highest wgpu-hal
/// supports: the device then runs at its own version (≤ 1.3), which is what wgpu-hal assumes when
/// it chooses features and the SPIR-V version (asking for 1.2 on a 1.3 device makes naga emit
/// SPIR-V 1.6 for a device limited to 1.5, as the validation layer reports).
fn vulkan_versions(entry: &ash::Entry) -> Result<(u32, u32), XrError> {
    // SAFETY: `entry` holds a loaded Vulkan loader; vkEnumerateInstanceVersion has no other
    // precondition.
    let loader = unsafe { entry.try_enumerate_instance_version() }
        .map_err(|result| XrError::Vulkan {
            call: "vkEnumerateInstanceVersion",
            result,
        })?
        .unwrap_or(vk::API_VERSION_1_0);
    if loader < vk::API_VERSION_1_1 {
        return Err(XrError::Unsupported(
            "the Vulkan loader is older than 1.1".into(),
        ));
    }
    Ok((loader, vk::API_VERSION_1_3))
}

/// Where the Vulkan instance, physical device and device come from. In use: always the OpenXR
/// runtime ([`XrVulkan`]); the tests use plain Vulkan to check the rest of [`create_vulkan`]
/// (the wrapping into wgpu) on lavapipe.
trait VulkanSource {
    /// Whether the runtime accepts Vulkan API version `api`.
    fn check_version(&self, api: u32) -> Result<(), XrError>;
    /// Create the instance from `info` (which outlives the call).
    fn create_instance(
        &self,
        entry: &ash::Entry,
        info: &vk::InstanceCreateInfo<'_>,
    ) -> Result<vk::Instance, XrError>;
    /// The physical device to use on `instance` (made by `create_instance`).
    fn physical_device(&self, instance: &ash::Instance) -> Result<vk::PhysicalDevice, XrError>;
    /// Create the device on `phd` from `info` (which outlives the call).
    fn create_device(
        &self,
        entry: &ash::Entry,
        instance: &ash::Instance,
        phd: vk::PhysicalDevice,
        info: &vk::DeviceCreateInfo<'_>,
    ) -> Result<vk::Device, XrError>;
}

/// The OpenXR runtime makes the Vulkan objects (`XR_KHR_vulkan_enable2`).
struct XrVulkan<'a> {
    instance: &'a xr::Instance,
    system: xr::SystemId,
}

fn get_instance_proc_addr(entry: &ash::Entry) -> XrGetInstanceProcAddr {
    // SAFETY: ash's and openxr-sys's vkGetInstanceProcAddr types are the same C signature
    // (VkInstance handle, const char* → optional function pointer), spelled differently.
    unsafe {
        std::mem::transmute::<vk::PFN_vkGetInstanceProcAddr, XrGetInstanceProcAddr>(
            entry.static_fn().get_instance_proc_addr,
        )
    }
}

impl VulkanSource for XrVulkan<'_> {
    fn check_version(&self, api: u32) -> Result<(), XrError> {
        // Required before any Vulkan object is made for the session (XR_KHR_vulkan_enable2).
        let reqs = self
            .instance
            .graphics_requirements::<xr::Vulkan>(self.system)
            .map_err(xr_err("xrGetVulkanGraphicsRequirements2KHR"))?;
        let api_xr = xr::Version::new(
            vk::api_version_major(api) as u16,
            vk::api_version_minor(api) as u16,
            0,
        );
        if api_xr < reqs.min_api_version_supported
            || api_xr.major() > reqs.max_api_version_supported.major()
        {
            return Err(XrError::Unsupported(format!(
                "the runtime needs Vulkan {}..{}.x, the loader offers {}",
                reqs.min_api_version_supported,
                reqs.max_api_version_supported.major(),
                api_xr
            )));
        }
        Ok(())
    }

    fn create_instance(
        &self,
        entry: &ash::Entry,
        info: &vk::InstanceCreateInfo<'_>,
    ) -> Result<vk::Instance, XrError> {
        // SAFETY: `info` and everything it points to live across the call (borrowed by the
        // caller); the proc-addr function is the loader's own entry point.
        let raw = unsafe {
            self.instance.create_vulkan_instance(
                self.system,
                get_instance_proc_addr(entry),
                std::ptr::from_ref(info).cast(),
            )
        }
        .map_err(xr_err("xrCreateVulkanInstanceKHR"))?
        .map_err(|r| XrError::Vulkan {
            call: "vkCreateInstance",
            result: vk::Result::from_raw(r),
        })?;
        Ok(vk::Instance::from_raw(raw as usize as u64))
    }

    fn physical_device(&self, instance: &ash::Instance) -> Result<vk::PhysicalDevice, XrError> {
        // SAFETY: `instance` was made by xrCreateVulkanInstanceKHR for this system.
        let raw = unsafe {
            self.instance.vulkan_graphics_device(
                self.system,
                instance.handle().as_raw() as usize as *const _,
            )
        }
        .map_err(xr_err("xrGetVulkanGraphicsDevice2KHR"))?;
        Ok(vk::PhysicalDevice::from_raw(raw as usize as u64))
    }

    fn create_device(
        &self,
        entry: &ash::Entry,
        _instance: &ash::Instance,
        phd: vk::PhysicalDevice,
        info: &vk::DeviceCreateInfo<'_>,
    ) -> Result<vk::Device, XrError> {
        // SAFETY: `info` and its chain live across the call (borrowed by the caller); `phd` is
        // the device the runtime named; the runtime adds the extensions it needs.
        let raw = unsafe {
            self.instance.create_vulkan_device(
                self.system,
                get_instance_proc_addr(entry),
                phd.as_raw() as usize as *const _,
                std::ptr::from_ref(info).cast(),
            )
        }
        .map_err(xr_err("xrCreateVulkanDeviceKHR"))?
        .map_err(|r| XrError::Vulkan {
            call: "vkCreateDevice",
            result: vk::Result::from_raw(r),
        })?;
        Ok(vk::Device::from_raw(raw as usize as u64))
    }
}

/// Create the Vulkan instance and device through `source` (the OpenXR runtime) with what wgpu-hal
/// asks for, and wrap them into wgpu.
fn create_vulkan(source: &dyn VulkanSource) -> Result<VulkanThroughXr, XrError> {
    // SAFETY: loads the system's Vulkan loader (libvulkan.so.1), which is taken to conform to
    // the Vulkan spec; a missing library is an error.
    let entry = unsafe { ash::Entry::load() }.map_err(XrError::VulkanLoader)?;
    let (instance_api, app_api) = vulkan_versions(&entry)?;
    source.check_version(app_api)?;
    let flags = wgpu::InstanceFlags::empty();
    let extensions = wgpu::hal::vulkan::Instance::desired_extensions(&entry, instance_api, flags)
        .map_err(|source| XrError::HalInstance {
        what: "instance extensions",
        source,
    })?;
    let ext_ptrs: Vec<*const c_char> = extensions.iter().map(|s| s.as_ptr()).collect();
    let app = vk::ApplicationInfo::default()
        .application_name(c"kubi operator")
        .engine_name(c"kubi")
        .api_version(app_api);
    let create_info = vk::InstanceCreateInfo::default()
        .application_info(&app)
        .enabled_extension_names(&ext_ptrs);
    let raw_instance = source.create_instance(&entry, &create_info)?;
    // SAFETY: `raw_instance` is a live instance created from `entry`'s loader just above.
    let ash_instance = unsafe { ash::Instance::load(entry.static_fn(), raw_instance) };
    let physical_device = match source.physical_device(&ash_instance) {
        Ok(p) => p,
        Err(e) => {
            // SAFETY: nothing else holds the instance yet.
            unsafe { ash_instance.destroy_instance(None) };
            return Err(e);
        }
    };
    // (`ash::Instance`/`ash::Entry` are function tables, not owners: cloning them is free and
    // the handle itself now belongs to wgpu-hal.)
    // SAFETY: `ash_instance` was created from `entry` (instance version `instance_api`, as
    // wgpu-hal's own `init` passes it) with exactly `extensions`
    // (a superset of `desired_extensions` — it is that list) and `flags`; with no drop callback,
    // wgpu-hal owns and destroys it.
    let hal_instance = unsafe {
        wgpu::hal::vulkan::Instance::from_raw(
            entry.clone(),
            ash_instance.clone(),
            instance_api,
            0,
            None,
            extensions,
            flags,
            wgpu::MemoryBudgetThresholds::default(),
            false,
            None,
        )
    }
    .map_err(|source| XrError::HalInstance {
        what: "wgpu-hal instance",
        source,
    })?;
    let exposed = hal_instance
        .expose_adapter(physical_device)
        .ok_or_else(|| {
            XrError::Unsupported("wgpu cannot use the GPU the OpenXR runtime chose".into())
        })?;
    // SAFETY: `physical_device` belongs to `ash_instance`.
    let device_api =
        unsafe { ash_instance.get_physical_device_properties(physical_device) }.api_version;
    if device_api < vk::API_VERSION_1_1 {
        return Err(XrError::Unsupported("the GPU lacks Vulkan 1.1".into()));
    }
    // SAFETY: as above.
    let families =
        unsafe { ash_instance.get_physical_device_queue_family_properties(physical_device) };
    let queue_family = families
        .iter()
        .position(|f| f.queue_flags.contains(vk::QueueFlags::GRAPHICS))
        .ok_or_else(|| XrError::Unsupported("the GPU has no graphics queue".into()))?
        as u32;

    let features = wgpu::Features::empty();
    let limits =
        wgpu::Limits::downlevel_defaults().using_resolution(exposed.capabilities.limits.clone());
    let device_extensions: Vec<&'static CStr> =
        exposed.adapter.required_device_extensions(features);
    let dev_ext_ptrs: Vec<*const c_char> = device_extensions.iter().map(|s| s.as_ptr()).collect();
    let mut phd_features = exposed
        .adapter
        .physical_device_features(&device_extensions, features);
    let priorities = [1.0f32];
    let queue_info = [vk::DeviceQueueCreateInfo::default()
        .queue_family_index(queue_family)
        .queue_priorities(&priorities)];
    let device_info = phd_features.add_to_device_create(
        vk::DeviceCreateInfo::default()
            .queue_create_infos(&queue_info)
            .enabled_extension_names(&dev_ext_ptrs),
    );
    let raw_device = source.create_device(&entry, &ash_instance, physical_device, &device_info)?;
    // SAFETY: `raw_device` is a live device of `ash_instance`.
    let ash_device = unsafe { ash::Device::load(ash_instance.fp_v1_0(), raw_device) };
    // SAFETY: `ash_device` was created from this adapter's physical device with queue family
    // `queue_family` (one queue), the extensions `device_extensions` (exactly
    // `required_device_extensions(features)`, plus whatever the runtime added) and the features
    // of `physical_device_features(...)`; with no drop callback, wgpu-hal owns it.
    let open = unsafe {
        exposed.adapter.device_from_raw(
            ash_device,
            None,
            &device_extensions,
            features,
            &limits,
            &wgpu::MemoryHints::Performance,
            queue_family,
            0,
        )
    }
    .map_err(XrError::HalDevice)?;
    // SAFETY: `hal_instance` is a valid Vulkan instance; wgpu takes it over.
    let wgpu_instance = unsafe { wgpu::Instance::from_hal::<Vulkan>(hal_instance) };
    // SAFETY: `exposed` came from that very hal instance.
    let adapter = unsafe { wgpu_instance.create_adapter_from_hal(exposed) };
    // SAFETY: `open` came from this adapter, with `features` (requested exactly below).
    let (device, queue) = unsafe {
        adapter.create_device_from_hal(
            open,
            &wgpu::DeviceDescriptor {
                label: Some("kubi-xr"),
                required_features: features,
                required_limits: limits,
                ..Default::default()
            },
        )
    }
    .map_err(XrError::Device)?;
    Ok(VulkanThroughXr {
        gpu: Gpu {
            instance: wgpu_instance,
            adapter,
            device,
            queue,
        },
        raw_instance,
        physical_device,
        raw_device,
        queue_family,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::projection::{
        EyeDisplay, EyeRig, ImageModel, Side, ViewMode, head_pose_for_neck, plane_for,
    };
    use crate::render::{HeadlessHmd, HmdRenderer, eye_views};
    use crate::xr::session::{draw_eyes, padded_row, read_pixels};
    use kubi_protocol::camera::Intrinsics;
    use kubi_protocol::messages::NeckPose;

    #[test]
    fn swapchain_format_prefers_srgb_and_draws_through_unorm() {
        let raw = |f: vk::Format| f.as_raw() as u32;
        let offered = [
            raw(vk::Format::B8G8R8A8_UNORM),
            raw(vk::Format::B8G8R8A8_SRGB),
            raw(vk::Format::R8G8B8A8_SRGB),
        ];
        let best = SwapchainFormat::choose(&offered).unwrap();
        assert_eq!(best.formats(), FORMATS[0]);
        assert_eq!(best.view(), wgpu::TextureFormat::Rgba8Unorm);
        let bgra = SwapchainFormat::choose(&[raw(vk::Format::B8G8R8A8_SRGB)]).unwrap();
        assert_eq!(bgra.formats().1, wgpu::TextureFormat::Bgra8UnormSrgb);
        assert_eq!(bgra.view(), wgpu::TextureFormat::Bgra8Unorm);
        assert!(SwapchainFormat::choose(&[raw(vk::Format::R16G16B16A16_SFLOAT)]).is_none());
    }

    /// Plain Vulkan in place of the runtime: checks everything [`create_vulkan`] and
    /// [`wrap_images`] do besides the four OpenXR calls.
    struct PlainVulkan;

    impl VulkanSource for PlainVulkan {
        fn check_version(&self, _api: u32) -> Result<(), XrError> {
            Ok(())
        }
        fn create_instance(
            &self,
            entry: &ash::Entry,
            info: &vk::InstanceCreateInfo<'_>,
        ) -> Result<vk::Instance, XrError> {
            // SAFETY: `info` is valid for the call (borrowed).
            let i =
                unsafe { entry.create_instance(info, None) }.map_err(|result| XrError::Vulkan {
                    call: "vkCreateInstance",
                    result,
                })?;
            Ok(i.handle())
        }
        fn physical_device(&self, instance: &ash::Instance) -> Result<vk::PhysicalDevice, XrError> {
            // SAFETY: `instance` is live.
            let all = unsafe { instance.enumerate_physical_devices() }.map_err(|result| {
                XrError::Vulkan {
                    call: "vkEnumeratePhysicalDevices",
                    result,
                }
            })?;
            all.first()
                .copied()
                .ok_or_else(|| XrError::Unsupported("no physical device".into()))
        }
        fn create_device(
            &self,
            _entry: &ash::Entry,
            instance: &ash::Instance,
            phd: vk::PhysicalDevice,
            info: &vk::DeviceCreateInfo<'_>,
        ) -> Result<vk::Device, XrError> {
            // SAFETY: `phd` belongs to `instance`; `info` is valid for the call (borrowed).
            let d = unsafe { instance.create_device(phd, info, None) }.map_err(|result| {
                XrError::Vulkan {
                    call: "vkCreateDevice",
                    result,
                }
            })?;
            Ok(d.handle())
        }
    }

    /// A fresh sRGB image as an OpenXR runtime would make it for kubi's swapchain.
    fn raw_image(gpu: &Gpu, w: u32, h: u32) -> (vk::Image, vk::DeviceMemory) {
        // SAFETY: the device is Vulkan (made by create_vulkan); the image and its memory are
        // created, bound and later destroyed on that device only.
        unsafe {
            let hal = gpu.device.as_hal::<Vulkan>().unwrap();
            let dev = hal.raw_device();
            let image = dev
                .create_image(
                    &vk::ImageCreateInfo::default()
                        .flags(vk::ImageCreateFlags::MUTABLE_FORMAT)
                        .image_type(vk::ImageType::TYPE_2D)
                        .format(vk::Format::R8G8B8A8_SRGB)
                        .extent(vk::Extent3D {
                            width: w,
                            height: h,
                            depth: 1,
                        })
                        .mip_levels(1)
                        .array_layers(1)
                        .samples(vk::SampleCountFlags::TYPE_1)
                        .tiling(vk::ImageTiling::OPTIMAL)
                        .usage(
                            vk::ImageUsageFlags::COLOR_ATTACHMENT
                                | vk::ImageUsageFlags::TRANSFER_SRC,
                        ),
                    None,
                )
                .unwrap();
            let req = dev.get_image_memory_requirements(image);
            let props = hal
                .shared_instance()
                .raw_instance()
                .get_physical_device_memory_properties(hal.raw_physical_device());
            let index = (0..props.memory_type_count)
                .find(|&i| {
                    req.memory_type_bits & (1 << i) != 0
                        && props.memory_types[i as usize]
                            .property_flags
                            .contains(vk::MemoryPropertyFlags::DEVICE_LOCAL)
                })
                .unwrap();
            let memory = dev
                .allocate_memory(
                    &vk::MemoryAllocateInfo::default()
                        .allocation_size(req.size)
                        .memory_type_index(index),
                    None,
                )
                .unwrap();
            dev.bind_image_memory(image, memory, 0).unwrap();
            (image, memory)
        }
    }

    #[test]
    fn the_wgpu_interop_renders_exactly_what_the_headless_renderer_does() {
        let vkx =
            create_vulkan(&PlainVulkan).expect("a Vulkan device (lavapipe: `cargo xtask setup`)");
        let gpu = Arc::new(vkx.gpu);
        let (iw, ih) = (96, 64);
        let image = ImageModel {
            width: iw,
            height: ih,
            intrinsics: Intrinsics::zed_mini(iw, ih),
        };
        let rgba: Vec<u8> = (0..iw * ih)
            .flat_map(|i| {
                let (x, y) = (i % iw, i / iw);
                [
                    (x * 255 / iw) as u8,
                    (y * 255 / ih) as u8,
                    ((x ^ y) * 7) as u8,
                    255,
                ]
            })
            .collect();
        let (w, h) = (80, 72);
        let display = EyeDisplay::from_fov_angles(w, h, -0.8, 0.7, 0.6, -0.65);
        let rig = EyeRig::default();
        let neck = NeckPose::new(0.1, 0.5);
        let head = head_pose_for_neck(&NeckPose::new(0.15, 0.45), [0.0; 3]);
        let planes = Side::BOTH.map(|s| {
            Some(plane_for(
                ViewMode::Decoupled,
                &neck,
                &head,
                &rig,
                s,
                image,
                1.0,
            ))
        });
        let views = eye_views(&head, &rig, planes);

        let mut headless = HeadlessHmd::new(Arc::clone(&gpu), [display; 2]);
        let mut renderer = HmdRenderer::new(
            Arc::clone(&gpu),
            [display; 2],
            wgpu::TextureFormat::Rgba8Unorm,
        );
        for side in Side::BOTH {
            headless.renderer.upload(side, &rgba, iw, ih).unwrap();
            renderer.upload(side, &rgba, iw, ih).unwrap();
        }
        let want = headless.render(&views, true).unwrap().unwrap();
        let background = want.eyes[0]
            .chunks_exact(4)
            .filter(|p| p[..3] == want.eyes[0][..3])
            .count();
        assert!(
            background < (w * h) as usize / 2,
            "the image should fill most of the view ({background} background pixels)"
        );

        let raw = [raw_image(&gpu, w, h), raw_image(&gpu, w, h)];
        let eyes = raw.map(|(img, _)| {
            // SAFETY: `img` was made by `raw_image` on this device exactly as `wrap_images`
            // describes (R8G8B8A8_SRGB, MUTABLE_FORMAT, COLOR_ATTACHMENT | TRANSFER_SRC, one
            // layer and mip, w×h), is fresh (UNINITIALIZED) and is destroyed only after the
            // textures are dropped and the GPU is idle (the end of this test).
            unsafe {
                wrap_images(
                    &gpu.device,
                    &[img.as_raw()],
                    (w, h),
                    wgpu::TextureFormat::Rgba8UnormSrgb,
                    wgpu::TextureFormat::Rgba8Unorm,
                    "test-swapchain",
                    wgpu::TextureUses::UNINITIALIZED,
                )
            }
            .unwrap()
        });
        let bufs = [0, 1].map(|_| {
            gpu.device.create_buffer(&wgpu::BufferDescriptor {
                label: None,
                size: u64::from(padded_row(w)) * u64::from(h),
                usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
                mapped_at_creation: false,
            })
        });
        // Twice: the second frame starts from the state the first handed the images back in.
        for _ in 0..2 {
            draw_eyes(
                &renderer,
                [&eyes[0].textures[0], &eyes[1].textures[0]],
                [&eyes[0].views[0], &eyes[1].views[0]],
                &views,
                Some((&bufs, w, h)),
            );
            let got = read_pixels(&gpu, &bufs, w, h, false).unwrap();
            // Through the UNORM view the sRGB image holds the camera bytes unchanged.
            assert!(got.eyes == want.eyes, "interop frame differs from headless");
        }
        drop(eyes);
        gpu.wait().unwrap();
        // SAFETY: the GPU is idle and wgpu never owned these (no-op drop callback).
        unsafe {
            let hal = gpu.device.as_hal::<Vulkan>().unwrap();
            for (img, mem) in raw {
                hal.raw_device().destroy_image(img, None);
                hal.raw_device().free_memory(mem, None);
            }
        }
    }
}
